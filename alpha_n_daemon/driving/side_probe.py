"""The side probe: back over a tag along a slanted line to learn which side of it the
robot passed.

A straight pass over a tag measures how far beside it the antenna went, not on which side
(localization/tag_pass.py), so the estimate splits into two mirror-image hypotheses. Driving
on, the two diverge: each took the pass's correction of the heading with the opposite sign,
so 3 m later they disagree by several centimetres across the corridor, and whichever the
robot steers by, the other would put the next tag out of reach (6 cm). The probe settles
it on the spot instead: stopped just past the tag, the robot turns a few degrees and backs
over the tag again along a line that, by the likelier hypothesis, passes the tag at half
the offset of the first pass, on the same side. By the rival it passes at one and a half
times the offset. The two predict different chords (or a read against no read), so the
back pass, weighed by each hypothesis in the filter, tells them apart; then the robot
turns back and drives on.

Pure geometry: poses are (x, y, theta) of the axle, the antenna `reader_offset_m` ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the back line should pass the tag at this fraction of the first pass's offset
TARGET_FRACTION = 0.5
#: candidate turns, either way, in this step, up to MAX_TURN_RAD
TURN_STEP_RAD = math.radians(0.25)
MAX_TURN_RAD = math.radians(30.0)
#: the two hypotheses' predicted offsets on the back line must differ by this much
MIN_DISCRIMINATION_M = 0.012
#: back this far past the tag (beyond the read range) so the field is surely left
PAST_FIELD_M = 0.03

XYTheta = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ProbePlan:
    turn_rad: float  # the in-place turn before backing, CCW positive
    back_m: float  # how far to back along the turned heading (likelier hypothesis)
    offset_best_m: float  # where the back line passes the tag, by each hypothesis
    offset_rival_m: float


def _antenna(pose: XYTheta, offset_m: float) -> tuple[float, float]:
    x, y, theta = pose
    return x + offset_m * math.cos(theta), y + offset_m * math.sin(theta)


def tag_in_frame(pose: XYTheta, tag_xy: tuple[float, float],
                 reader_offset_m: float) -> tuple[float, float]:
    """(along, left) of the tag from the antenna, in the robot's frame."""
    ax, ay = _antenna(pose, reader_offset_m)
    dx, dy = tag_xy[0] - ax, tag_xy[1] - ay
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return dx * c + dy * s, -dx * s + dy * c


def _turned(pose: XYTheta, turn_rad: float) -> XYTheta:
    return pose[0], pose[1], pose[2] + turn_rad


def plan_probe(best: XYTheta, rival: XYTheta, tag_xy: tuple[float, float],
               reader_offset_m: float, read_range_m: float) -> ProbePlan | None:
    """The probe for a tag the robot has just passed; None when there is nothing to learn
    (the tag is not behind, or no turn makes the hypotheses predict different passes)."""
    along, left = tag_in_frame(best, tag_xy, reader_offset_m)
    if along >= 0.0 or abs(left) >= read_range_m:
        return None
    goal = TARGET_FRACTION * left
    steps = int(MAX_TURN_RAD / TURN_STEP_RAD)
    turn = min((k * TURN_STEP_RAD for k in range(-steps, steps + 1)),
               key=lambda phi: abs(tag_in_frame(_turned(best, phi), tag_xy,
                                                reader_offset_m)[1] - goal))
    back_along, offset_best = tag_in_frame(_turned(best, turn), tag_xy, reader_offset_m)
    offset_rival = tag_in_frame(_turned(rival, turn), tag_xy, reader_offset_m)[1]
    if back_along >= 0.0 or abs(abs(offset_best) - abs(offset_rival)) < MIN_DISCRIMINATION_M:
        return None
    return ProbePlan(turn, -back_along + read_range_m + PAST_FIELD_M, offset_best, offset_rival)
