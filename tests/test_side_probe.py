"""The side probe's geometry by hand: after a straight pass beside a tag, a slanted back
line passes inside the field by the likelier hypothesis and outside it by its mirror image
(or, too close to the tag to turn that far, at different chords); nothing to plan when the
tag is not behind, out of reach, or the hypotheses agree."""

from __future__ import annotations

import math

import pytest

from alpha_n_daemon.driving.side_probe import (
    MIN_DISCRIMINATION_M,
    READ_MARGIN_M,
    TARGET_FRACTION,
    plan_probe,
    tag_in_frame,
)

R = 0.06
OFFSET = 0.04  # antenna ahead of the axle
TAG = (2.0, 0.0)


def mirror(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """The same pose reflected across the tag's line (the corridor's axis, y = 0)."""
    return pose[0], -pose[1], -pose[2]


def test_tag_in_frame_measures_from_the_antenna() -> None:
    assert tag_in_frame((1.0, 0.0, 0.0), TAG, OFFSET) == pytest.approx((0.96, 0.0))
    along, left = tag_in_frame((2.0, -1.0, math.pi / 2), TAG, OFFSET)
    assert (along, left) == pytest.approx((1.0 - OFFSET, 0.0))
    assert tag_in_frame((2.0, 0.0, 0.0), (1.9, 0.03), 0.0) == pytest.approx((-0.1, 0.03))


def test_the_back_line_reads_the_tag_by_one_side_and_misses_it_by_the_other() -> None:
    # stopped 12 cm past the tag, having passed it 4 cm to its right (tag on the left)
    best = (TAG[0] + 0.12 - OFFSET, -0.04, 0.0)
    rival = mirror(best)
    plan = plan_probe(best, rival, TAG, OFFSET, R)
    assert plan is not None
    assert abs(plan.offset_best_m) <= R - READ_MARGIN_M + 1e-9  # a read, by the best
    assert abs(plan.offset_rival_m) >= R + READ_MARGIN_M - 1e-9  # no read, by the rival
    assert 0 < abs(math.degrees(plan.turn_rad)) <= 45.0
    # backing the planned distance along the turned heading crosses the whole field
    heading = best[2] + plan.turn_rad
    end = (best[0] - plan.back_m * math.cos(heading), best[1] - plan.back_m * math.sin(heading),
           heading)
    along_end, left_end = tag_in_frame(end, TAG, OFFSET)
    assert along_end > R  # the tag is now ahead of the antenna, beyond the field
    assert left_end == pytest.approx(plan.offset_best_m, abs=1e-9)  # a straight line
    # the closest approach of the back line is the planned offset
    closest = min(math.dist(tag_in_frame((best[0] - s * math.cos(heading),
                                          best[1] - s * math.sin(heading), heading),
                                         TAG, OFFSET), (0.0, 0.0))
                  for s in [i * 0.001 for i in range(int(plan.back_m * 1000))])
    assert closest == pytest.approx(abs(plan.offset_best_m), abs=0.002)


def test_too_close_to_turn_that_far_the_chords_tell_the_sides_apart() -> None:
    # the antenna at the axle, stopped 3 cm past the tag: no turn of 45 degrees or less
    # moves the line the 4 cm across that would take the rival out of the field
    best = (TAG[0] + 0.03, -0.035, 0.0)
    plan = plan_probe(best, mirror(best), TAG, 0.0, R)
    assert plan is not None
    assert plan.offset_best_m == pytest.approx(TARGET_FRACTION * 0.035, abs=0.002)
    # by the rival the same turn swings the line the other way: farther from the tag
    assert abs(plan.offset_rival_m) > abs(plan.offset_best_m) + MIN_DISCRIMINATION_M


def test_no_probe_when_the_tag_is_ahead_out_of_reach_or_the_hypotheses_agree() -> None:
    ahead = (TAG[0] - 0.2, -0.03, 0.0)
    assert plan_probe(ahead, mirror(ahead), TAG, OFFSET, R) is None
    beside = (TAG[0] + 0.1, -0.07, 0.0)  # 7 cm: it never was in the field
    assert plan_probe(beside, mirror(beside), TAG, OFFSET, R) is None
    past = (TAG[0] + 0.1, -0.03, 0.0)
    assert plan_probe(past, past, TAG, OFFSET, R) is None  # nothing to tell apart
