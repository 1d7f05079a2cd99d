"""Giving way to a person walking towards the robot along the corridor.

A person coming head-on down a 1.2 m corridor leaves the local planner nothing: every
rollout meets them within its horizon, it brakes in the middle of the corridor, and they
walk into it. A delivery robot does what a polite person does instead: it pulls over to the
side of the corridor with more room and stops there, facing them, until they have passed,
then rejoins the centre line and drives on. With no room to either side it backs off along
the way it came to the nearest place that has room (a junction, a wider stretch) and steps
aside there.

`find_oncoming` is the trigger: a tracked obstacle ahead, confidently walking towards the
robot (its speed along the corridor, minus `CONFIDENCE_SIGMAS` standard errors, above
`MIN_ONCOMING_SPEED_MPS`), mostly along the corridor rather than across it (crossing people
are the local planner's), closing faster than `MIN_CLOSING_SPEED_MPS`, whose swept band
overlaps the robot's lane, and who will meet the robot within this corridor (or at its end,
where the robot stops) within `YIELD_HORIZON_S`.

`plan_refuge` is the choice of where to stand: per side, the lateral room between the
person's band and the wall (the footprint must keep `MIN_GAP_M` from both; with room to
spare it stands `PREFERRED_GAP_M` from the person, not against the wall, to keep the detour
short), reached either by pulling over diagonally now or by backing off first, whichever
gets the robot out of the person's way in time, nearest first.

`HeadOnYield` runs it: idle -> pulling_over (or backing_off then pulling_over) -> waiting ->
rejoining -> idle, one command per control period. Each manoeuvre is a short list of plain
steps (stop, turn in place, straight leg), so the detour stays a few decimetres off the
centre line and ends on it, facing along the corridor, where the corridor-following and the
tag reads take over again. Waiting ends when the person is predicted (constant velocity,
`obstacle_tracks`) to be behind the robot, has stopped, or is gone, and the way back to the
centre line is clear; after `MAX_WAIT_S` the robot gives up waiting and leaves it to the
local planner.

Pure: no clock reads, no randomness; every input comes through `step`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from alpha_n_daemon.driving.follower import Segment, follow_command, turn_command, wrap
from alpha_n_daemon.driving.obstacle_tracks import CorridorTrack
from alpha_n_daemon.messages import Pose

#: a person must be walking towards the robot at least this fast (minus the uncertainty)
MIN_ONCOMING_SPEED_MPS = 0.12
#: ... by this many standard errors of the fitted velocity
CONFIDENCE_SIGMAS = 2.0
#: and the gap between them closing at least this fast
MIN_CLOSING_SPEED_MPS = 0.15
#: give way to people who will meet the robot within this time
YIELD_HORIZON_S = 12.0
#: the robot's lane: its footprint plus this much to each side
LANE_MARGIN_M = 0.1
#: footprint-to-wall and footprint-to-person gap the robot keeps at least while it stands aside
MIN_GAP_M = 0.02
#: ... and the gap to the person's band it keeps where the corridor has room for it
PREFERRED_GAP_M = 0.1
#: pulling over ahead: the diagonal's angle to the corridor
PULL_OVER_ANGLE_RAD = math.radians(45.0)
#: the robot must be out of the person's way this long before they get there
REQUIRED_SLACK_S = 0.5
#: backing off: speed, and the spacing of the places behind the robot that are considered
BACKOFF_SPEED_MPS = 0.2
BACKOFF_STEP_M = 0.1
#: a person is past once their back is this far behind the robot's footprint
PASS_MARGIN_M = 0.15
#: a person slower than this (plus the uncertainty) is standing
STANDING_SPEED_MPS = 0.08
#: standing aside, the robot watches the centre line this far ahead of it
WATCH_AHEAD_M = 4.0
#: longest wait at the side before handing over to the local planner
MAX_WAIT_S = 45.0
#: ties between the sides (less than this difference in room) go to KEEP_SIDE (-1: right)
SIDE_TIE_M = 0.01
KEEP_SIDE = -1
#: probing the room beside the centre line: this far out, in these steps
PROBE_REACH_M = 1.0
PROBE_STEP_M = 0.01
#: a refuge or rejoin point stays this far short of the corridor's end (where the executor
#: ends the move)
END_MARGIN_M = 0.05
#: stopped (m/s) before a turn in place
STOPPED_MPS = 0.02


class Walls(Protocol):
    """The corridor map's free space (navigation.FreeSpace)."""

    def clearance(self, points: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, slots=True)
class YieldParams:
    robot_radius_m: float
    cruise_mps: float
    max_accel_mps2: float
    turn_rate_rps: float
    backoff_speed_mps: float = BACKOFF_SPEED_MPS


@dataclass(frozen=True, slots=True)
class Oncoming:
    """A person who will meet the robot head-on."""

    key: int
    time_to_meet_s: float
    meet_along: float  # where, along the corridor


@dataclass(frozen=True, slots=True)
class Refuge:
    """Where to stand aside, (along, lateral) in the corridor's frame, and how to get there.

    manoeuvre: "stay" (already out of the way: stop there), "pull_over" (a diagonal leg
    forward), "back_aside" (a diagonal leg backwards), "back_off" (reverse along the centre
    line to `along`, then a leg straight across; with side 0 there is no room anywhere and
    the robot waits on the centre line there).
    """

    along: float
    lateral: float
    side: int  # +1 left of the centre line, -1 right, 0 none
    manoeuvre: str
    slack_s: float  # time to spare before the person gets there (< 0: too late to be sure)
    room_m: float  # free width beside the person's band, less the footprint and gaps
    reverse_mps: float = BACKOFF_SPEED_MPS  # speed of the reversing legs

    @property
    def back_off(self) -> bool:
        return self.manoeuvre == "back_off"


@dataclass(frozen=True, slots=True)
class YieldCommand:
    v: float
    omega: float
    phase: str


# ---------------------------------------------------------------------- the trigger


def find_oncoming(robot_along: float, robot_lateral: float, tracks: Sequence[CorridorTrack],
                  segment_length: float, stop_at_end: bool, params: YieldParams,
                  ) -> Oncoming | None:
    """The first person who will meet the robot head-on in this corridor, or None.

    The robot is taken to drive on at cruise speed along its lane (to the corridor's end,
    where it stops when `stop_at_end`).
    """
    R = params.robot_radius_m
    best: Oncoming | None = None
    for tr in tracks:
        if not tr.fitted or tr.v_along + CONFIDENCE_SIGMAS * tr.sigma_v > -MIN_ONCOMING_SPEED_MPS:
            continue  # not confidently walking towards the robot
        if abs(tr.v_lateral) > abs(tr.v_along):
            continue  # crossing: the local planner yields to that
        if params.cruise_mps - tr.v_along < MIN_CLOSING_SPEED_MPS:
            continue
        gap = tr.along - tr.radius - (robot_along + R)
        if gap < -R:
            continue  # beside or behind the robot already
        gap = max(gap, 0.0)
        t = gap / (params.cruise_mps - tr.v_along)
        meet = robot_along + params.cruise_mps * t
        if meet > segment_length:
            if not stop_at_end:
                continue  # they meet beyond this corridor, if at all
            meet = segment_length
            t = max(tr.along - tr.radius - R - segment_length, 0.0) / -tr.v_along
        if t > YIELD_HORIZON_S:
            continue
        low, high = _band(tr, t)
        reach = R + LANE_MARGIN_M
        if high < robot_lateral - reach or low > robot_lateral + reach:
            continue  # walks past the robot's lane
        if best is None or t < best.time_to_meet_s:
            best = Oncoming(tr.key, t, meet)
    return best


def _band(tr: CorridorTrack, t: float) -> tuple[float, float]:
    """The lateral band the person's body sweeps from now until time t."""
    later = tr.lateral + tr.v_lateral * max(t, 0.0)
    return min(tr.lateral, later) - tr.radius, max(tr.lateral, later) + tr.radius


def arrival_time(tr: CorridorTrack, along: float, robot_radius: float) -> float:
    """When the person's front reaches a robot standing at `along` (inf: never)."""
    if tr.v_along >= 0.0:
        return math.inf
    return max(tr.along - tr.radius - along - robot_radius - MIN_GAP_M, 0.0) / -tr.v_along


def coming(tr: CorridorTrack, robot_along: float, robot_radius: float) -> bool:
    """While the robot stands aside: does this track keep it there? Anything on or near the
    centre line ahead (up to WATCH_AHEAD_M) that is not known to stand still or walk away:
    a person still coming, or a new sighting whose motion is not known yet."""
    if tr.along + tr.radius < robot_along - robot_radius - PASS_MARGIN_M:
        return False  # past
    if tr.along - tr.radius > robot_along + robot_radius + WATCH_AHEAD_M:
        return False  # far off
    if abs(tr.lateral) > tr.radius + robot_radius + LANE_MARGIN_M:
        return False  # off the centre line's lane
    if not tr.fitted:
        return True
    spread = CONFIDENCE_SIGMAS * tr.sigma_v
    standing = tr.speed + spread < STANDING_SPEED_MPS
    leaving = tr.v_along - spread > MIN_ONCOMING_SPEED_MPS
    return not (standing or leaving)


# ---------------------------------------------------------------------- where to stand


class CorridorRoom:
    """Clearance in a corridor's frame: to the walls and to the tracked obstacles other than
    the person being yielded to (where they stand now, or will be at time `t` if moving)."""

    def __init__(self, segment: Segment, walls: Walls, others: Sequence[CorridorTrack]):
        self.segment = segment
        self.walls = walls
        self.others = list(others)
        self._u = (math.cos(segment.heading), math.sin(segment.heading))

    def to_map(self, along: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        ux, uy = self._u
        return np.stack([self.segment.x0 + along * ux - lateral * uy,
                         self.segment.y0 + along * uy + lateral * ux], axis=-1)

    def clearance(self, along: np.ndarray, lateral: np.ndarray,
                  t: np.ndarray | float = 0.0) -> np.ndarray:
        """Centre clearance at corridor points (P,) at times t from now (P,) or scalar."""
        along = np.asarray(along, dtype=float)
        lateral = np.asarray(lateral, dtype=float)
        clear = self.walls.clearance(self.to_map(along, lateral))
        t_arr = np.broadcast_to(np.asarray(t, dtype=float), along.shape)
        for tr in self.others:
            oa = tr.along + tr.v_along * t_arr
            ol = tr.lateral + tr.v_lateral * t_arr
            clear = np.minimum(clear, np.hypot(along - oa, lateral - ol) - tr.radius)
        return clear

    def reach(self, along: float, side: int, need: float) -> float:
        """How far from the centre line, on `side`, the clearance stays >= need without a
        break (-inf: not even on the centre line)."""
        m = np.arange(0.0, PROBE_REACH_M + 1e-9, PROBE_STEP_M)
        ok = self.clearance(np.full_like(m, along), side * m) >= need
        if not ok[0]:
            return -math.inf
        bad = np.flatnonzero(~ok)
        return float(m[bad[0] - 1]) if len(bad) else float(m[-1])

    def path_clear(self, a0: float, l0: float, a1: float, l1: float, need: float) -> bool:
        """The straight path (a0, l0) -> (a1, l1) keeps clearance >= need (the start is
        allowed the clearance it already has)."""
        n = max(2, math.ceil(math.hypot(a1 - a0, l1 - l0) / 0.02) + 1)
        f = np.linspace(0.0, 1.0, n)
        clear = self.clearance(a0 + f * (a1 - a0), l0 + f * (l1 - l0))
        return bool((clear[1:] >= min(need, clear[0] - 1e-6)).all())


def _stand_at(band: tuple[float, float], side: int, reach: float,
              R: float) -> tuple[float, float] | None:
    """(lateral to stand at, room) on `side` beside the person's band, or None."""
    inner = (band[1] if side > 0 else -band[0]) + R + MIN_GAP_M  # magnitude, on `side`
    room = reach - inner
    if room < 0.0:
        return None
    magnitude = min(inner + PREFERRED_GAP_M - MIN_GAP_M, inner + 0.5 * room)
    return side * magnitude, room


def _turn_time(angle: float, params: YieldParams) -> float:
    return abs(angle) / (0.8 * params.turn_rate_rps) + 0.2


def _leg_time(distance: float, speed: float, params: YieldParams) -> float:
    return distance / speed + speed / params.max_accel_mps2


def plan_refuge(robot_along: float, robot_lateral: float, robot_speed: float,
                threat: CorridorTrack, room: CorridorRoom, segment_length: float,
                params: YieldParams) -> Refuge:
    """Where to stand aside for `threat`, and how to get there (see the module docstring).

    In order: stay, if the robot is out of the way already; pull over diagonally ahead;
    back aside diagonally; back off along the centre line to the nearest place with room
    (one with room to spare around the footprint if the way back has one). The first that
    is out of the person's way `REQUIRED_SLACK_S` before they get there wins, the side with
    more room first; if none is, the one with the most time to spare.
    """
    R = params.robot_radius_m
    need = R + MIN_GAP_M
    v = max(robot_speed, 0.0)
    t_stop = v / params.max_accel_mps2
    a_stop = robot_along + v * v / (2.0 * params.max_accel_mps2)
    last = segment_length - END_MARGIN_M
    walk = max(-threat.v_along, 1e-3)
    # backing away from someone faster than the usual reversing speed: match them
    reverse = min(params.cruise_mps, max(params.backoff_speed_mps, 1.1 * walk))

    def band(along: float) -> tuple[float, float]:
        """The person's band while passing a robot standing at `along`."""
        until = arrival_time(threat, along, R) + (2.0 * (threat.radius + R)
                                                  + PASS_MARGIN_M) / walk
        return _band(threat, min(until, YIELD_HORIZON_S))

    # already out of the person's way (standing aside when they come): stay there
    side = 1 if robot_lateral > 0.0 else -1
    low, high = band(a_stop)
    inner = (high if side > 0 else -low) + R + MIN_GAP_M
    here = float(room.clearance(np.array([a_stop]), np.array([robot_lateral]))[0])
    if abs(robot_lateral) >= inner and here >= need:
        return Refuge(a_stop, robot_lateral, side, "stay",
                      arrival_time(threat, a_stop, R) - t_stop, here - need, reverse)

    def diagonal(side: int, direction: int) -> Refuge | None:
        """Stand beside the person on `side`, reached diagonally forward (+1) or back (-1)."""
        stand = _stand_at(band(a_stop), side, room.reach(a_stop, side, need), R)
        if stand is None:
            return None
        shift = abs(stand[0] - robot_lateral)
        along = a_stop + direction * shift / math.tan(PULL_OVER_ANGLE_RAD)
        along = min(max(along, 0.0), last)
        if direction * (along - a_stop) < 0.05:
            return None  # no room for the diagonal before the corridor's end (or start)
        stand = _stand_at(band(along), side, room.reach(along, side, need), R)
        if stand is None or not room.path_clear(a_stop, robot_lateral, along, stand[0], need):
            return None
        lateral, free = stand
        distance = math.hypot(along - a_stop, lateral - robot_lateral)
        turn = math.atan2(lateral - robot_lateral, abs(along - a_stop))
        speed = params.cruise_mps if direction > 0 else reverse
        t_clear = t_stop + _turn_time(turn, params) + _leg_time(distance, speed, params)
        return Refuge(along, lateral, side, "pull_over" if direction > 0 else "back_aside",
                      arrival_time(threat, along, R) - t_clear, free, reverse)

    tried: list[Refuge] = []
    for direction in (1, -1):
        options = [r for r in (diagonal(sd, direction) for sd in (KEEP_SIDE, -KEEP_SIDE))
                   if r is not None]
        in_time = [r for r in options if r.slack_s >= REQUIRED_SLACK_S]
        if in_time:
            return _roomier(in_time)
        tried += options

    behind: list[tuple[Refuge, bool]] = []  # (refuge, room to spare around it)
    along = min(a_stop, robot_along) - BACKOFF_STEP_M
    while along >= 0.0:
        if not room.path_clear(robot_along, robot_lateral, along, 0.0, need):
            break  # the way back is shut from here on
        here_options = []
        for sd in (KEEP_SIDE, -KEEP_SIDE):
            stand = _stand_at(band(along), sd, room.reach(along, sd, need), R)
            if stand is None or not room.path_clear(along, 0.0, along, stand[0], need):
                continue
            t_clear = (t_stop + _leg_time(abs(a_stop - along), reverse, params)
                       + _turn_time(math.pi / 2, params)
                       + _leg_time(abs(stand[0]), params.cruise_mps, params))
            here_options.append(Refuge(along, stand[0], sd, "back_off",
                                       arrival_time(threat, along, R) - t_clear, stand[1],
                                       reverse))
        if here_options:
            best = _roomier(here_options)
            spare = float(room.clearance(np.array([along]), np.array([best.lateral]))[0])
            behind.append((best, spare >= R + PREFERRED_GAP_M))
        along -= BACKOFF_STEP_M
    for want_spare in (True, False):
        for refuge, spare in behind:
            if refuge.slack_s >= REQUIRED_SLACK_S and (spare or not want_spare):
                return refuge
    candidates = tried + [r for r, _ in behind]
    if candidates:
        return max(candidates, key=lambda r: r.slack_s)  # too late to be sure: the best try
    # no room anywhere: back off along the way it came, and wait on the centre line
    return Refuge(0.0, 0.0, 0, "back_off", -math.inf, 0.0, reverse)


def _roomier(refuges: list[Refuge]) -> Refuge:
    """The refuge with more room; ties to the first (KEEP_SIDE's, as the lists are built)."""
    best = refuges[0]
    for r in refuges[1:]:
        if r.room_m > best.room_m + SIDE_TIE_M:
            best = r
    return best


# ---------------------------------------------------------------------- the manoeuvres


@dataclass(frozen=True, slots=True)
class _Stop:
    pass


@dataclass(frozen=True, slots=True)
class _FacePoint:
    along: float
    lateral: float
    away: bool = False  # turn the back to it (to reverse there)


@dataclass(frozen=True, slots=True)
class _Face:
    heading_offset: float  # relative to the corridor's heading


@dataclass(frozen=True, slots=True)
class _Leg:
    along: float
    lateral: float
    reverse: bool = False


_Step = _Stop | _FacePoint | _Face | _Leg


@dataclass
class _Manoeuvre:
    phase: str
    steps: list[_Step]
    leg: Segment | None = None  # the running leg, from where it started
    heading: float | None = None  # the running turn's target


@dataclass
class HeadOnYield:
    """The give-way behaviour for one corridor at a time (`reset` when the move changes)."""

    params: YieldParams
    phase: str = "idle"
    threat_key: int | None = None
    refuge: Refuge | None = None
    #: keys of people predicted to have walked past: the caller sets them aside
    passed: list[int] = field(default_factory=list)
    _manoeuvre: _Manoeuvre | None = None
    _wait_since: float = 0.0
    _reverse_mps: float = BACKOFF_SPEED_MPS
    _given_up: set[int] = field(default_factory=set)

    @property
    def active(self) -> bool:
        return self.phase != "idle"

    def reset(self) -> None:
        self.phase = "idle"
        self.threat_key = None
        self.refuge = None
        self._manoeuvre = None

    def take_passed(self) -> list[int]:
        out, self.passed = self.passed, []
        return out

    def step(self, pose: Pose, velocity: tuple[float, float], segment: Segment,
             stop_at_end: bool, tracks: Sequence[CorridorTrack], walls: Walls,
             t: float) -> YieldCommand | None:
        """This period's command while giving way; None: drive on as usual."""
        along, lateral = segment.progress(pose)
        self._given_up &= {tr.key for tr in tracks}  # forgotten tracks need no memory
        live = [tr for tr in tracks if tr.key not in self._given_up]
        if self.phase in ("idle", "rejoining"):
            threat = find_oncoming(along, lateral, live, segment.length, stop_at_end,
                                   self.params)
            if threat is not None:
                self._start(pose, velocity, segment, along, lateral, threat, live, walls)
        if self.phase == "waiting":
            self._watch(pose, segment, stop_at_end, along, live, walls, t)
        if self.phase == "idle":
            return None
        return self._drive(pose, velocity, segment, t)

    # ---- decisions

    def _start(self, pose: Pose, velocity: tuple[float, float], segment: Segment,
               along: float, lateral: float, threat: Oncoming,
               tracks: Sequence[CorridorTrack], walls: Walls) -> None:
        person = next(tr for tr in tracks if tr.key == threat.key)
        room = CorridorRoom(segment, walls, [tr for tr in tracks if tr.key != threat.key])
        refuge = plan_refuge(along, lateral, velocity[0], person, room, segment.length,
                             self.params)
        self.threat_key, self.refuge = threat.key, refuge
        steps: list[_Step] = [_Stop()]
        if refuge.manoeuvre == "back_off":
            steps += [_Face(0.0), _Leg(refuge.along, 0.0, reverse=True)]
            if refuge.side:
                steps += [_FacePoint(refuge.along, refuge.lateral),
                          _Leg(refuge.along, refuge.lateral)]
        elif refuge.manoeuvre == "back_aside":
            steps += [_FacePoint(refuge.along, refuge.lateral, away=True),
                      _Leg(refuge.along, refuge.lateral, reverse=True)]
        elif refuge.manoeuvre == "pull_over":
            steps += [_FacePoint(refuge.along, refuge.lateral),
                      _Leg(refuge.along, refuge.lateral)]
        steps.append(_Face(0.0))
        self.phase = "backing_off" if refuge.back_off else "pulling_over"
        self._reverse_mps = refuge.reverse_mps
        self._manoeuvre = _Manoeuvre(self.phase, steps)

    def _watch(self, pose: Pose, segment: Segment, stop_at_end: bool, along: float,
               tracks: Sequence[CorridorTrack], walls: Walls, t: float) -> None:
        """Waiting at the side: rejoin once nobody is coming down the centre line any more
        (past, stopped, walking away or gone) and the way back to it is clear."""
        R = self.params.robot_radius_m
        if t - self._wait_since > MAX_WAIT_S:
            if self.threat_key is not None:
                self._given_up.add(self.threat_key)
            self.reset()  # the local planner takes it from here
            return
        if any(coming(tr, along, R) for tr in tracks):
            return
        past = [tr.key for tr in tracks
                if tr.fitted and tr.v_along < -MIN_ONCOMING_SPEED_MPS
                and tr.along + tr.radius < along - R]
        others = [tr for tr in tracks if tr.key not in past]
        room = CorridorRoom(segment, walls, others)
        lateral = segment.progress(pose)[1]
        for target in self._rejoin_points(segment, along, lateral):
            if self._rejoin_clear(room, along, lateral, target):
                break
        else:
            return  # the way back is not clear yet
        self.passed.extend(past)
        self.phase = "rejoining"
        self._manoeuvre = _Manoeuvre("rejoining", [
            _FacePoint(*target), _Leg(*target), _Face(0.0)])

    def _rejoin_points(self, segment: Segment, along: float,
                       lateral: float) -> list[tuple[float, float]]:
        """Where to meet the centre line again: diagonally ahead, else straight across."""
        ahead = min(along + abs(lateral) / math.tan(PULL_OVER_ANGLE_RAD),
                    segment.length - END_MARGIN_M)
        points = [(ahead, 0.0)] if ahead > along + 0.05 else []
        return points + [(along, 0.0)]

    def _rejoin_clear(self, room: CorridorRoom, along: float, lateral: float,
                      target: tuple[float, float]) -> bool:
        p = self.params
        need = p.robot_radius_m + MIN_GAP_M
        n = max(2, math.ceil(math.hypot(target[0] - along, target[1] - lateral) / 0.02) + 1)
        f = np.linspace(0.0, 1.0, n)
        a = along + f * (target[0] - along)
        lat = lateral + f * (target[1] - lateral)
        dist = f * math.hypot(target[0] - along, target[1] - lateral)
        when = _turn_time(math.pi / 2, p) + dist / p.cruise_mps + p.cruise_mps / p.max_accel_mps2
        clear = room.clearance(a, lat, when)
        return bool((clear[1:] >= min(need, clear[0] - 1e-6)).all())

    # ---- driving the steps

    def _drive(self, pose: Pose, velocity: tuple[float, float], segment: Segment,
               t: float) -> YieldCommand | None:
        m = self._manoeuvre
        if m is None:  # waiting
            return YieldCommand(0.0, 0.0, self.phase)
        while m.steps:
            step = m.steps[0]
            cmd = self._step_command(step, m, pose, velocity, segment)
            if cmd is not None:
                return YieldCommand(cmd[0], cmd[1], m.phase)
            m.steps.pop(0)
            m.leg, m.heading = None, None
            if m.phase == "backing_off" and isinstance(step, _Leg) and step.reverse:
                m.phase = self.phase = "pulling_over"
        # the manoeuvre is over
        self._manoeuvre = None
        if m.phase == "rejoining":
            self.reset()
            return None
        self.phase = "waiting"
        self._wait_since = t
        return YieldCommand(0.0, 0.0, self.phase)

    def _step_command(self, step: _Step, m: _Manoeuvre, pose: Pose,
                      velocity: tuple[float, float], segment: Segment,
                      ) -> tuple[float, float] | None:
        """The command of the running step, or None when it is done."""
        p = self.params
        if isinstance(step, _Stop):
            return (0.0, 0.0) if abs(velocity[0]) > STOPPED_MPS else None
        if isinstance(step, _FacePoint | _Face):
            if m.heading is None:
                if isinstance(step, _Face):
                    m.heading = segment.heading + step.heading_offset
                else:
                    x, y = self._to_map(segment, step.along, step.lateral)
                    if math.hypot(x - pose.x, y - pose.y) < 0.03:
                        return None  # already there
                    m.heading = math.atan2(y - pose.y, x - pose.x)
                    if step.away:
                        m.heading = wrap(m.heading + math.pi)
            if abs(velocity[0]) > STOPPED_MPS:
                return 0.0, 0.0
            omega, done = turn_command(pose, m.heading, p.turn_rate_rps)
            return None if done else (0.0, omega)
        # a straight leg
        if m.leg is None:
            x, y = self._to_map(segment, step.along, step.lateral)
            if math.hypot(x - pose.x, y - pose.y) < 0.02:
                return None
            m.leg = Segment(pose.x, pose.y, x, y)
        if step.reverse:
            v, omega, arrived = reverse_command(pose, m.leg, self._reverse_mps,
                                                p.max_accel_mps2, p.turn_rate_rps)
        else:
            v, omega, arrived = follow_command(pose, m.leg, p.cruise_mps, p.max_accel_mps2,
                                               p.turn_rate_rps, True)
        return None if arrived else (v, omega)

    @staticmethod
    def _to_map(segment: Segment, along: float, lateral: float) -> tuple[float, float]:
        ux, uy = math.cos(segment.heading), math.sin(segment.heading)
        return segment.x0 + along * ux - lateral * uy, segment.y0 + along * uy + lateral * ux


K_HEADING = 3.0  # as the follower's
K_CROSS_TRACK = 2.5
REVERSE_CREEP_MPS = 0.04


def reverse_command(pose: Pose, leg: Segment, speed: float, max_accel: float,
                    max_rate: float) -> tuple[float, float, bool]:
    """(v, omega, arrived) for backing straight along `leg`, facing away from its end."""
    along, offset = leg.progress(pose)
    remaining = leg.length - along
    if remaining <= 0.01:
        return 0.0, 0.0, True
    v = -min(speed, max(REVERSE_CREEP_MPS, math.sqrt(2.0 * max_accel * remaining)))
    facing = leg.heading + math.pi  # the robot looks back up the leg
    # the leg points the way the robot moves, so the law is the follower's: a heading error
    # of the back turns the path as a heading error of the front does going forward
    omega = K_HEADING * wrap(facing - pose.theta) - K_CROSS_TRACK * offset
    return v, max(-max_rate, min(max_rate, omega)), False
