"""Driving a grid move: turn in place to the corridor's heading, then follow its centre line.

Both are proportional laws on the estimated pose, clamped to the robot's limits:
- turning: yaw rate proportional to the heading error;
- following: the heading is steered toward the line (cross-track error) and along it
  (heading error); speed is the cruise speed, capped so the robot can still stop at the end
  of the corridor (v <= sqrt(2 a d)) and by the nearest obstacle ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from alpha_n_daemon.messages import Pose

K_HEADING = 3.0  # rad/s per rad of heading error
K_CROSS_TRACK = 2.5  # rad/s per m off the centre line
TURN_TOLERANCE_RAD = math.radians(2.0)
ARRIVAL_TOLERANCE_M = 0.01
CREEP_SPEED_MPS = 0.04  # slowest useful forward speed (below it the wheels barely turn)


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True, slots=True)
class Segment:
    """A straight leg from (x0, y0) to (x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def heading(self) -> float:
        return math.atan2(self.y1 - self.y0, self.x1 - self.x0)

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def progress(self, pose: Pose) -> tuple[float, float]:
        """(distance along the leg from its start, signed offset to the left of it)."""
        ux, uy = math.cos(self.heading), math.sin(self.heading)
        dx, dy = pose.x - self.x0, pose.y - self.y0
        return dx * ux + dy * uy, -dx * uy + dy * ux


#: a heading change this large is a turn-around: either way round costs about the same
TURN_AROUND_RAD = math.radians(150.0)


def planned_turn(error_rad: float, rotation_rad: float) -> float:
    """The signed angle to turn in place for a heading change of `error_rad` (wrapped to
    +-pi): the short way, except a turn-around, which goes the way that brings the net
    rotation so far (`rotation_rad`, counter-clockwise positive) back toward zero. A gyro's
    scale error (or the wheels' track error) turns the heading by a fraction of the net
    rotation, so turn-arounds that undo each other, and the turns before them, leave none
    of it, where two the same way round leave 2 x 360 degrees x the error (3.6 degrees at
    0.5%)."""
    if abs(error_rad) < TURN_AROUND_RAD:
        return error_rad
    other = error_rad - math.copysign(2.0 * math.pi, error_rad)
    return min((error_rad, other), key=lambda turn: abs(rotation_rad + turn))


def turn_command(pose: Pose, target_heading: float, max_rate: float) -> tuple[float, bool]:
    """(yaw rate, done) for an in-place turn, the short way."""
    return turn_rate(wrap(target_heading - pose.theta), max_rate)


def turn_rate(error: float, max_rate: float) -> tuple[float, bool]:
    """(yaw rate, done) for an in-place turn with `error` radians (signed) still to go."""
    if abs(error) <= TURN_TOLERANCE_RAD:
        return 0.0, True
    rate = max(-max_rate, min(max_rate, K_HEADING * error))
    # never so slow that the wheels stall just short of the target
    minimum = 0.25 * max_rate
    if abs(rate) < minimum:
        rate = math.copysign(minimum, error)
    return rate, False


def follow_command(
    pose: Pose,
    segment: Segment,
    cruise_mps: float,
    max_accel_mps2: float,
    max_rate: float,
    stop_at_end: bool,
    speed_cap_mps: float | None = None,
) -> tuple[float, float, bool]:
    """(v, omega, arrived) for following `segment`."""
    along, offset = segment.progress(pose)
    remaining = segment.length - along
    if remaining <= ARRIVAL_TOLERANCE_M:
        return 0.0, 0.0, True
    v = cruise_mps
    if stop_at_end:
        v = min(v, max(CREEP_SPEED_MPS, math.sqrt(2.0 * max_accel_mps2 * remaining)))
    if speed_cap_mps is not None:
        v = min(v, speed_cap_mps)
    heading_error = wrap(segment.heading - pose.theta)
    omega = K_HEADING * heading_error - K_CROSS_TRACK * offset
    omega = max(-max_rate, min(max_rate, omega))
    return v, omega, False
