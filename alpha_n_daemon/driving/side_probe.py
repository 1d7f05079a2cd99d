"""The side probe: back over a tag along a slanted line to learn which side of it the
robot passed.

A straight pass over a tag measures how far beside it the antenna went, not on which side
(localization/tag_pass.py), so the estimate splits into two mirror-image hypotheses. Driving
on, the two diverge: each took the pass's correction of the heading with the opposite sign,
so 3 m later they disagree by several centimetres across the corridor, and whichever the
robot steers by, the other would put the next tag out of reach (6 cm). The probe settles
it on the spot instead: stopped just past the tag, the robot turns a few degrees and
backs over the tag again along a slanted line. Both hypotheses move across the corridor by
about the same amount, so the line is chosen to pass the tag well inside the field by the
likelier one and well outside it by the rival (READ_MARGIN_M either way): a read, or its
absence, tells them apart 20 to 1 at a read probability of 0.95, where chords of different
lengths would say little. When no turn gets both margins (the first pass was too close to
the tag's line), the line passes at half the first pass's offset by the likelier
hypothesis (TARGET_FRACTION) and farther by the rival, and the chords differ. The filter
weighs the back pass by each hypothesis; then the robot turns back and drives on.

Pure geometry: poses are (x, y, theta) of the axle, the antenna `reader_offset_m` ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the back line should pass this far inside the field by the likelier hypothesis and this
#: far outside it by the rival (a read against no read) ...
READ_MARGIN_M = 0.015
#: ... or, when no turn gets that, at this fraction of the first pass's offset
TARGET_FRACTION = 0.5
#: candidate turns, either way, in this step, up to MAX_TURN_RAD
TURN_STEP_RAD = math.radians(0.25)
MAX_TURN_RAD = math.radians(45.0)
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
    steps = int(MAX_TURN_RAD / TURN_STEP_RAD)
    turns = [k * TURN_STEP_RAD for k in range(-steps, steps + 1)]

    def offsets(phi: float) -> tuple[float, float, float]:
        back_along, by_best = tag_in_frame(_turned(best, phi), tag_xy, reader_offset_m)
        return back_along, by_best, tag_in_frame(_turned(rival, phi), tag_xy, reader_offset_m)[1]

    def read_margin(phi: float) -> float:
        _, by_best, by_rival = offsets(phi)
        return min(read_range_m - abs(by_best), abs(by_rival) - read_range_m)

    # the smallest turn that gets both margins, else the chord plan
    telling = [phi for phi in turns if read_margin(phi) >= READ_MARGIN_M]
    if telling:
        turn = min(telling, key=abs)
    else:
        goal = TARGET_FRACTION * left
        turn = min(turns, key=lambda phi: abs(offsets(phi)[1] - goal))
    back_along, offset_best, offset_rival = offsets(turn)
    if back_along >= 0.0 or abs(abs(offset_best) - abs(offset_rival)) < MIN_DISCRIMINATION_M:
        return None
    return ProbePlan(turn, -back_along + read_range_m + PAST_FIELD_M, offset_best, offset_rival)
