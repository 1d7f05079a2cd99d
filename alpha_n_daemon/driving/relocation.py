"""The relocation search (paper abstract and section 4): when the robot has lost its place, it
sweeps its RFID antenna over the floor with the wheels at >= 200 RPM until it reads a tag.

Where: the tag lies where the estimate puts it, give or take the position's uncertainty, so
the search covers a rectangle around that point, aligned with the corridor: `search_sigmas`
standard deviations of the position along the corridor and across it (no wider than the
corridor's free width: a robot farther off would have met the wall), nearest first.

How: in lanes along the corridor, 1.5 read ranges apart, in the order 0, +1, -1, +2, -2, ...
from the centre line, driven alternately forward and backward ("shuttling") with the faster
wheel at the scan RPM: lane 0 forward to the far end and back, then each lane from the end
the previous one finished at. Between lanes the robot turns a quarter turn toward the next
lane, drives across to it and turns back, at its ordinary turn rate (at the scan RPM a turn
in place overshoots by tens of degrees). It never turns round: every turn is undone by one
the other way, so the track's (or gyro's) scale error cancels and the heading keeps what
the estimate knows. (A spiral turns the robot once per ring, and each turn multiplies that
error: ten rings with a 1% error leave the heading 36 degrees off.) When every lane is done
without a read, the rectangle grows (x 1.6 along) and the lanes start again.

The lanes are clipped to the floor's free space (a dead end, a corner) with the footprint
kept clear of the walls. Pure pursuit on the estimated pose, forward or in reverse, with the
faster wheel at the scan RPM; the speed loop holds both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from alpha_n_daemon.driving.follower import turn_command
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.navigation.geometry import FreeSpace

#: pure pursuit looks this far along the lane
LOOKAHEAD_M = 0.25
#: each growth of the searched rectangle, along the corridor
GROWTH = 1.6
#: the robot is this far off its lane's offset: move across to it first
SHIFT_IF_OFF_M = 0.04
#: the robot is this far off the lanes' direction: turn to square up first
ALIGN_IF_OFF_RAD = math.radians(30.0)
#: a lane the walls leave shorter than this is skipped
MIN_LANE_M = 0.05
#: the lanes stay at least this long (a tag at the node needs some travel to be read)
MIN_HALF_LENGTH_M = 0.2
#: ... and grow no longer than this (where walls leave every lane too short, the rounds
#: come quickly: unbounded, the growth ran the lanes' ends out to overflow)
MAX_HALF_LENGTH_M = 100.0


def lane_offsets(half_width_m: float, spacing_m: float) -> list[float]:
    """Lateral offsets of the lanes, nearest the centre line first: 0, +s, -s, +2s, ..."""
    count = int(half_width_m // spacing_m)
    out = [0.0]
    for k in range(1, count + 1):
        out += [k * spacing_m, -k * spacing_m]
    return out


@dataclass
class ShuttleSearch:
    scan_rpm: float  # the faster wheel's speed (>= 200 RPM, validated in the config)
    wheel_diameter_m: float
    track_width_m: float
    centre: tuple[float, float]  # where the tag should be
    axis_rad: float  # the corridor's direction (lanes run along it)
    spacing_m: float  # between lanes (about 1.5 read ranges: sweeps overlap)
    half_length_m: float  # searched along the axis, each side of the centre
    half_width_m: float  # searched across it
    free_space: FreeSpace | None = None
    keep_clear_m: float = 0.0  # footprint radius plus margin kept from the walls
    #: more room kept at a lane's ends: reversing at the scan speed, the robot runs on a bit
    end_margin_m: float = 0.1
    turn_rate_rps: float = 1.5  # for the quarter turns between lanes
    rounds: int = field(default=0, init=False)  # completed passes over all lanes
    #: the last command drove along a lane (at the scan RPM), not between lanes
    sweeping: bool = field(default=False, init=False)
    _lanes: list[tuple[float, int]] = field(default_factory=list, init=False)
    _lane: int = field(default=0, init=False)
    _ends: tuple[float, float] = field(default=(0.0, 0.0), init=False)
    _shift: int | None = field(default=None, init=False)  # stage of the move to a lane
    _facing: float = field(default=0.0, init=False)  # the heading the move returns to

    def __post_init__(self) -> None:
        self.half_length_m = max(MIN_HALF_LENGTH_M, self.half_length_m)
        self._plan_lanes()

    @property
    def speed_mps(self) -> float:
        return self.scan_rpm / 60.0 * math.pi * self.wheel_diameter_m

    @property
    def searching(self) -> tuple[float, float]:
        """(along, across) half-extents of the rectangle being swept now (`rounds` passes
        over the smaller ones are done)."""
        return self.half_length_m, self.half_width_m

    # ------------------------------------------------------------------ lanes

    def _plan_lanes(self) -> None:
        """Lane 0 forward and back, then the others alternately forward and backward."""
        offsets = [o for o in lane_offsets(self.half_width_m, self.spacing_m)
                   if o == 0.0 or self._fits(0.0, o)]
        self._lanes = [(0.0, 1), (0.0, -1)]
        direction = 1
        for offset in offsets[1:]:
            self._lanes.append((offset, direction))
            direction = -direction
        self._lane = 0
        self._ends = self._lane_ends(self._lanes[0][0])

    def _to_world(self, along: float, across: float) -> tuple[float, float]:
        ux, uy = math.cos(self.axis_rad), math.sin(self.axis_rad)
        return (self.centre[0] + along * ux - across * uy,
                self.centre[1] + along * uy + across * ux)

    def _local(self, x: float, y: float) -> tuple[float, float]:
        ux, uy = math.cos(self.axis_rad), math.sin(self.axis_rad)
        dx, dy = x - self.centre[0], y - self.centre[1]
        return dx * ux + dy * uy, -dx * uy + dy * ux

    def _fits(self, along: float, across: float) -> bool:
        if self.free_space is None:
            return True
        point = np.array([self._to_world(along, across)])
        return bool(self.free_space.clearance(point)[0] >= self.keep_clear_m)

    def time_to_sweep(self) -> float:
        """Seconds for one pass over every lane of the current rectangle."""
        return len(self._lanes) * 2 * self.half_length_m / self.speed_mps

    def _lane_ends(self, offset: float) -> tuple[float, float]:
        """How far back and ahead along this lane the footprint fits (free space)."""
        if self.free_space is None:
            return -self.half_length_m, self.half_length_m
        steps = np.linspace(0.0, self.half_length_m, 24)
        ends = []
        for sign in (-1.0, 1.0):
            points = np.array([self._to_world(sign * s, offset) for s in steps])
            ok = self.free_space.clearance(points) >= self.keep_clear_m + self.end_margin_m
            last = len(steps) - 1 if ok.all() else max(0, int(np.argmin(ok)) - 1)
            ends.append(sign * float(steps[last]))
        return ends[0], ends[1]

    def _next_lane(self) -> None:
        """On to the next lane that has room to drive (a lane the walls leave no length of
        is skipped); after the last one the rectangle grows and the lanes start again."""
        for _ in range(4 * len(self._lanes) + 4):
            self._lane += 1
            if self._lane >= len(self._lanes):
                self.rounds += 1
                self.half_length_m = min(self.half_length_m * GROWTH, MAX_HALF_LENGTH_M)
                self._plan_lanes()  # lane 0 again, forward, from the end we are at
            self._ends = self._lane_ends(self._lanes[self._lane][0])
            if self._ends[1] - self._ends[0] >= MIN_LANE_M:
                return

    # ------------------------------------------------------------------ driving

    def wheel_rpm(self, pose_xy_theta: tuple[float, float, float]) -> tuple[float, float]:
        """(left, right) RPM for this control period."""
        x, y, theta = pose_xy_theta
        along, across = self._local(x, y)
        offset, direction = self._lanes[self._lane]
        if self._shift is None and abs(across - offset) > SHIFT_IF_OFF_M:
            self._shift, self._facing = 0, self._facing_axis(theta)
        self.sweeping = False
        if self._shift is not None:
            command = self._shift_rpm(theta, across, offset)
            if command is not None:
                return command
        facing = self._facing_axis(theta)
        if abs(math.sin(theta - self.axis_rad)) > math.sin(ALIGN_IF_OFF_RAD):
            return self._turn_rpm(theta, facing)  # square up with the lanes first
        self.sweeping = True
        end = self._ends[1] if direction > 0 else self._ends[0]
        if direction * (along - end) >= -0.01:  # this lane is done
            self._next_lane()
            offset, direction = self._lanes[self._lane]
            end = self._ends[1] if direction > 0 else self._ends[0]
        # the pursued point stays a lookahead ahead, past the lane's end too: a point
        # closing in on the robot would make the curvature blow up near the end
        tx, ty = self._to_world(along + direction * LOOKAHEAD_M, offset)
        # forward if the robot faces the way the lane goes, else in reverse (never turn round)
        ahead = math.cos(facing - self.axis_rad) * direction
        v = 1.0 if ahead > 0 else -1.0
        heading = theta if v > 0 else theta + math.pi
        distance = math.hypot(tx - x, ty - y)
        alpha = math.atan2(ty - y, tx - x) - heading
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        curvature = 2.0 * math.sin(alpha) / max(distance, LOOKAHEAD_M / 2)
        # driving along the path at speed V: omega = V k either way; v = +/-V
        return self._scaled(v, curvature)

    def _facing_axis(self, theta: float) -> float:
        """The lane direction (the axis or its reverse) nearer the robot's heading."""
        return self.axis_rad if math.cos(theta - self.axis_rad) >= 0 else self.axis_rad + math.pi

    def _shift_rpm(self, theta: float, across: float, offset: float) -> tuple[float, float] | None:
        """The move to the next lane's offset (a quarter turn toward it, across, and the
        quarter turn back); None once the robot is on it."""
        side = 1.0 if offset > across else -1.0
        across_heading = self.axis_rad + side * math.pi / 2
        if self._shift == 0:
            if not _turned(theta, across_heading):
                return self._turn_rpm(theta, across_heading)
            self._shift = 1
        if self._shift == 1:
            if abs(offset - across) > 0.01:
                return self._scaled(min(1.0, 0.15 + 2.0 * abs(offset - across)), 0.0)
            self._shift = 2
        if not _turned(theta, self._facing):
            return self._turn_rpm(theta, self._facing)
        self._shift = None
        return None

    def _turn_rpm(self, theta: float, target: float) -> tuple[float, float]:
        """An in-place turn to square up with the lanes (at the search's start), at the
        robot's ordinary turn rate: the wheels spinning at the scan RPM would overshoot
        the heading by tens of degrees."""
        omega, _ = turn_command(Pose(0.0, 0.0, theta, 0.0), target, self.turn_rate_rps)
        rpm = omega * self.track_width_m / 2 / (math.pi * self.wheel_diameter_m) * 60.0
        return -rpm, rpm

    def _scaled(self, v: float, omega: float) -> tuple[float, float]:
        half = self.track_width_m / 2
        left, right = v - omega * half, v + omega * half
        size = max(abs(v), 1e-9)  # the faster wheel at the scan RPM times |v|
        scale = self.scan_rpm * size / max(abs(left), abs(right))
        return left * scale, right * scale


def _turned(theta: float, target: float) -> bool:
    return turn_command(Pose(0.0, 0.0, theta, 0.0), target, 1.0)[1]
