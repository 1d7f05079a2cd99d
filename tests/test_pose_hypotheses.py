"""Pose hypotheses: a straight pass that cannot tell the side becomes two hypotheses, a
tag one of them should have read and did not tells them apart, a reset starts again."""

from __future__ import annotations

import math

import pytest

from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.hypotheses import PoseHypotheses
from alpha_n_daemon.localization.pose_filter import PoseFilter
from alpha_n_daemon.messages import Pose
from tests.test_tag_pass import R, Robot, make_filter


def passed_beside_a_tag() -> tuple[PoseHypotheses, Robot, dict[str, tuple[float, float]]]:
    # the robot drives 4 cm right of where it believes, straight over a tag's side
    tags = {"t1": (1.0, 0.0), "t2": (2.0, 0.04)}
    hyps = PoseHypotheses(make_filter(), tags, 0.0, R, 0.95)
    robot = Robot(hyps.hypotheses[0].filter, y0=-0.04, tag=tags["t1"])
    robot.f = hyps  # type: ignore[assignment]  # the robot feeds the set, not one filter
    robot.straight(1.15)
    assert robot.before is not None and robot.first is not None
    assert robot.last is not None and robot.gone is not None
    hyps.pass_fix("t1", tags["t1"], (robot.before, robot.first), (robot.last, robot.gone),
                  0.0, R, gate_m=1.0)
    return hyps, robot, tags


def lateral_errors(hyps: PoseHypotheses, robot: Robot) -> list[float]:
    return [float(h.filter.x[1]) - robot.y for h in hyps.hypotheses]


def test_a_pass_that_cannot_tell_the_side_splits_into_both_sides() -> None:
    hyps, robot, _ = passed_beside_a_tag()
    assert len(hyps.hypotheses) == 2 and hyps.splits == 1
    assert hyps.weights == pytest.approx([0.5, 0.5], abs=0.05)
    errors = sorted(abs(e) for e in lateral_errors(hyps, robot))
    assert errors[0] < 0.01  # the true side
    assert errors[1] == pytest.approx(0.08, abs=0.015)  # its mirror image


def test_a_tag_the_wrong_side_should_have_read_makes_it_fade() -> None:
    hyps, robot, tags = passed_beside_a_tag()
    # t2 lies on the line the wrong side believes it drives: it would read it, and does not
    # (the true robot passes 8 cm beside it)
    robot.tag = tags["t2"]
    robot.straight(1.4)
    best = hyps.best
    assert abs(float(best.x[1]) - robot.y) < 0.02  # the mirror image is 9 cm off
    assert max(hyps.weights) > 0.9


def test_a_pose_reset_starts_again_from_the_likeliest() -> None:
    hyps, robot, tags = passed_beside_a_tag()
    hyps.reset_on_tag(tags["t1"], 0.0, R, robot.t)
    assert len(hyps.hypotheses) == 1


def test_a_pass_over_the_tag_line_does_not_split() -> None:
    tags = {"t1": (1.0, 0.0)}
    hyps = PoseHypotheses(make_filter(), tags, 0.0, R, 0.95)
    robot = Robot(hyps.hypotheses[0].filter, y0=-0.005, tag=tags["t1"])
    robot.f = hyps  # type: ignore[assignment]
    robot.straight(1.15)
    assert robot.before is not None and robot.first is not None
    assert robot.last is not None and robot.gone is not None
    hyps.pass_fix("t1", tags["t1"], (robot.before, robot.first), (robot.last, robot.gone),
                  0.0, R, gate_m=1.0)
    assert len(hyps.hypotheses) == 1 and hyps.splits == 0


def test_the_runner_up_travels_in_the_pose_as_its_rival() -> None:
    hyps, robot, _ = passed_beside_a_tag()
    pose = hyps.pose
    assert pose.rival is not None
    best, other = sorted(hyps.hypotheses, key=lambda h: h.log_weight, reverse=True)
    assert (pose.x, pose.y) == pytest.approx((float(best.filter.x[0]), float(best.filter.x[1])))
    assert pose.rival == pytest.approx(tuple(float(v) for v in other.filter.x[:3]))
    # the rival is the mirror image: across the tag's line from the best
    assert (pose.y - 0.0) * (pose.rival[1] - 0.0) < 0


def test_a_single_hypothesis_has_no_rival() -> None:
    hyps = PoseHypotheses(make_filter(), {"t1": (1.0, 0.0)}, 0.0, R, 0.95)
    assert hyps.pose.rival is None


def test_an_estimate_that_already_knows_the_side_takes_it_without_splitting() -> None:
    # the estimate is sure of its place across the corridor (5 mm): the mirror side of a
    # pass 4 cm beside the tag is 16 sigmas away, so no second hypothesis is made
    cfg = LocalizationConfig(calibrate_online=False, initial_position_sigma_m=0.005,
                             read_range_sigma_m=0.002)
    sure = PoseFilter(Pose(0.0, -0.04, 0.0, 0.0), cfg, Robot.MPC, Robot.TRACK)
    tags = {"t1": (1.0, 0.0)}
    hyps = PoseHypotheses(sure, tags, 0.0, R, 0.95)
    robot = Robot(hyps.hypotheses[0].filter, y0=-0.04, tag=tags["t1"])
    robot.f = hyps  # type: ignore[assignment]
    robot.straight(1.15)
    assert robot.before is not None and robot.first is not None
    assert robot.last is not None and robot.gone is not None
    fix = hyps.pass_fix("t1", tags["t1"], (robot.before, robot.first),
                        (robot.last, robot.gone), 0.0, R, gate_m=1.0)
    assert fix.applied
    assert len(hyps.hypotheses) == 1 and hyps.splits == 0
    assert abs(float(hyps.best.x[1]) - robot.y) < 0.01  # kept its side, not the midpoint


def test_driving_on_out_of_the_field_says_nothing_about_the_sides() -> None:
    hyps, robot, _ = passed_beside_a_tag()
    robot.straight(0.5)
    assert len(hyps.hypotheses) == 2
    assert hyps.weights == pytest.approx([0.5, 0.5], abs=0.05)


def test_backing_over_the_tag_unread_fades_the_side_that_expected_the_read() -> None:
    # a side probe: turn 10 degrees right, back over the tag. The hypothesis right of the
    # tag (y < 0) backs up across it 1.5 cm beside it and would read it; its mirror passes
    # 6.5 cm beside it. No read comes: the mirror is the robot.
    hyps, robot, _ = passed_beside_a_tag()
    turn = round(math.radians(10.0) * Robot.TRACK / Robot.MPC / 2)
    robot.step(turn, -turn)
    for _ in range(round(0.4 / 0.006)):
        robot.step(-60, -60)
    assert max(hyps.weights) > 0.9
    assert float(hyps.best.x[1]) > 0.0  # the side whose back line missed the field


def test_a_read_the_hypothesis_passing_far_beside_the_tag_could_hardly_make_fades() -> None:
    # two hypotheses, one driving straight at the tag, one 9 cm beside its line: a read
    # is likely by the first, and by the second only if it is 1 sigma off across the way
    tags = {"t1": (1.0, 0.0)}
    hyps = PoseHypotheses(make_filter(), tags, 0.0, R, 0.95)
    beside = hyps.hypotheses[0].clone()
    beside.filter.x[1] += 0.09
    hyps.hypotheses.append(beside)
    robot = Robot(hyps.hypotheses[0].filter, y0=0.0, tag=tags["t1"])
    robot.f = hyps  # type: ignore[assignment]
    robot.straight(0.94)  # the antenna reaches the field's edge
    hyps.fix("t1", tags["t1"], robot.t, 0.0, R, 0.02, gate_m=1.0)
    on_line = max(range(2), key=lambda i: -abs(float(hyps.hypotheses[i].filter.x[1])))
    assert hyps.weights[on_line] > 0.9
