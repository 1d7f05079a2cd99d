"""A tag's whole pass as a fix: the geometry by hand, the pose filter using it (a corner
fixes the offset across the corridor the robot came along; a straight pass cannot tell the
side), and the RFID task publishing the polls that bracket entry and exit."""

from __future__ import annotations

import math

import pytest

from alpha_n_daemon.drivers.base import RfidReader, TagRead
from alpha_n_daemon.localization.config import LocalizationConfig
from alpha_n_daemon.localization.pose_filter import PoseFilter
from alpha_n_daemon.localization.tag_pass import Boundary, pass_geometry
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.rfid.config import RfidConfig
from alpha_n_daemon.rfid.payload import encode_payload
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import InlineWorker
from alpha_n_daemon.tasks.rfid import EXIT_POLLS, RfidPoller

R = 0.06


def on_circle(angle_deg: float, centre: tuple[float, float] = (0.0, 0.0)) -> Boundary:
    a = math.radians(angle_deg)
    return Boundary(centre[0] + R * math.cos(a), centre[1] + R * math.sin(a), 0.0)


# ---------------------------------------------------------------- geometry by hand


def test_a_straight_pass_gives_the_position_along_and_the_offset_but_not_its_side() -> None:
    # passing 4 cm to the left of a tag at the origin, heading east
    d = 0.04
    a = math.sqrt(R * R - d * d)
    g = pass_geometry(Boundary(-a, d, 0.0), Boundary(a, d, 0.0), [(0.0, d)], R, 0.0)
    assert g is not None
    assert g.offset_m == pytest.approx(d)
    assert g.midpoint == pytest.approx((0.0, d))
    found = sorted(g.candidates)
    assert len(found) == 2
    assert found[0] == pytest.approx((0.0, 0.0), abs=1e-9)
    assert found[1] == pytest.approx((0.0, 2 * d), abs=1e-9)
    # left open, the side's spread is the offset itself
    assert g.symmetric_cov[1, 1] == pytest.approx(d * d, rel=0.01)


def test_a_turn_on_the_tag_fixes_it_in_both_directions() -> None:
    # came east 3 cm right of the tag, stopped 1 cm short of it, turned north, drove off
    tag = (0.5, 0.2)
    entry = Boundary(tag[0] - math.sqrt(R * R - 0.03 ** 2), tag[1] - 0.03, 0.0)
    stop = (tag[0] - 0.01, tag[1] - 0.03)
    exit_ = Boundary(stop[0], tag[1] + math.sqrt(R * R - 0.01 ** 2), 0.0)
    path = [(stop[0] - 0.02, stop[1]), stop, (stop[0], stop[1] + 0.03)]
    g = pass_geometry(entry, exit_, path, R, 0.0)
    assert g is not None and len(g.candidates) == 1
    assert g.candidates[0] == pytest.approx(tag, abs=1e-9)


def test_turning_back_at_a_dead_end_puts_the_tag_ahead_of_where_it_turned() -> None:
    # entered heading east at 150 degrees on the circle, turned back, left at 210 degrees
    g = pass_geometry(on_circle(150), on_circle(210), [(-0.04, 0.0), (-0.03, 0.0)], R, 0.0)
    assert g is not None and len(g.candidates) == 1
    assert g.candidates[0] == pytest.approx((0.0, 0.0), abs=1e-9)


def test_boundary_points_are_the_middle_of_their_poll_bracket() -> None:
    b = Boundary.between((0.0, 0.0), (0.015, 0.0))
    assert (b.x, b.y) == pytest.approx((0.0075, 0.0))
    assert b.var == pytest.approx(0.015 ** 2 / 12)


def test_no_fix_from_a_chord_too_short_to_orient() -> None:
    assert pass_geometry(on_circle(90), on_circle(90), [], R, 0.0) is None


# ---------------------------------------------------------------- the filter using it


class Robot:
    """A true robot on wheels the filter knows exactly, polling one tag every step."""

    MPC = 0.0001
    TRACK = 0.15

    def __init__(self, filt: PoseFilter, y0: float, tag: tuple[float, float]):
        self.f = filt
        self.x, self.y, self.theta, self.t = 0.0, y0, 0.0, 0.0
        self.left = self.right = 0
        self.tag = tag
        self.inside = self._inside()
        self.last_t = 0.0
        self.before: float | None = None
        self.first: float | None = None
        self.last: float | None = None
        self.gone: float | None = None
        filt.update(0, 0, 0.0)

    def _inside(self) -> bool:
        return math.hypot(self.x - self.tag[0], self.y - self.tag[1]) <= R

    def step(self, dl: int, dr: int) -> None:
        self.left += dl
        self.right += dr
        ds = 0.5 * (dl + dr) * self.MPC
        dth = (dr - dl) * self.MPC / self.TRACK
        mid = self.theta + 0.5 * dth
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.theta += dth
        self.t += 0.02
        self.f.update(self.left, self.right, self.t)
        inside = self._inside()
        if inside and not self.inside:
            self.before, self.first = self.last_t, self.t
        if inside:
            self.last = self.t
        if self.inside and not inside:
            self.gone = self.t
        self.inside, self.last_t = inside, self.t

    def straight(self, metres: float) -> None:
        for _ in range(round(metres / 0.006)):
            self.step(60, 60)

    def turn_left(self) -> None:
        counts = round(math.pi / 2 * self.TRACK / 2 / self.MPC / 25)
        for _ in range(25):
            self.step(-counts, counts)

    def pass_fix(self, f: PoseFilter):
        assert self.before is not None and self.first is not None
        assert self.last is not None and self.gone is not None
        return f.pass_fix(self.tag, (self.before, self.first), (self.last, self.gone), 0.0, R,
                          gate_m=1.0)


def make_filter(x0: float = 0.0) -> PoseFilter:
    cfg = LocalizationConfig(calibrate_online=False, initial_position_sigma_m=0.03,
                             read_range_sigma_m=0.002)
    return PoseFilter(Pose(x0, 0.0, 0.0, 0.0), cfg, Robot.MPC, Robot.TRACK)


def test_a_corner_pass_corrects_the_offset_across_the_corridor_it_came_along() -> None:
    f = make_filter()
    robot = Robot(f, y0=-0.035, tag=(1.0, 0.0))  # 3.5 cm right of where the filter thinks
    robot.straight(1.0)
    robot.turn_left()
    robot.straight(0.12)
    assert f.x[1] - robot.y == pytest.approx(0.035, abs=0.002)  # the error before
    fix = robot.pass_fix(f)
    assert fix.applied
    assert abs(f.x[1] - robot.y) < 0.01
    assert abs(f.x[0] - robot.x) < 0.01


def test_a_pass_that_turned_round_on_the_tag_is_no_fix() -> None:
    # in to the tag, round on it, out the way it came: the antenna leaves the field where
    # it entered it, so the chord orients nothing (the first read was the fix)
    f = make_filter()
    robot = Robot(f, y0=0.0, tag=(1.0, 0.0))
    robot.straight(1.0)
    robot.turn_left()
    robot.turn_left()
    robot.straight(0.12)
    before = f.x.copy(), f.P.copy()
    fix = robot.pass_fix(f)
    assert not fix.applied and fix.reason == "turned round in the field"
    assert (f.x == before[0]).all() and (f.P == before[1]).all()


def test_a_straight_pass_fixes_the_position_along_and_leaves_the_side_open() -> None:
    f = make_filter(x0=-0.03)  # the estimate is also 3 cm behind
    robot = Robot(f, y0=-0.035, tag=(1.0, 0.0))
    robot.straight(1.15)
    before_y = f.x[1] - robot.y
    fix = robot.pass_fix(f)
    assert fix.applied
    assert abs(f.x[0] - robot.x) < 0.006
    # the side is not guessed: the lateral error is not made worse
    assert abs(f.x[1] - robot.y) <= abs(before_y) + 0.002


# ---------------------------------------------------------------- the RFID task


class ScriptedReader(RfidReader):
    """Answers each poll from a script: True = the tag is in the field."""

    def __init__(self, script: list[bool]):
        self.script = list(script)
        self.block = encode_payload("c0-1", corridor=True)

    def poll(self) -> TagRead | None:
        present = self.script.pop(0) if self.script else False
        return TagRead(b"\xb0\x00\x00\x01", self.block) if present else None


async def test_the_rfid_task_publishes_a_pass_with_the_polls_that_bracket_it() -> None:
    import asyncio

    bus = Bus()
    reader = ScriptedReader([False, False, True, True, False, True, False, False, False])
    poller = RfidPoller(reader, InlineWorker("rfid"), RfidConfig(driver="sim"), bus)
    loop = asyncio.get_running_loop()
    times = []
    for _ in range(9):
        times.append(loop.time())
        await poller.poll_once(loop.time())
        await asyncio.sleep(0.01)
    passes = bus.tag_passes.drain()
    assert len(passes) == 1
    p = passes[0]
    assert p.node_id == "c0-1"
    # one empty poll inside the pass does not end it; EXIT_POLLS in a row do
    assert EXIT_POLLS == 2
    assert p.before_t == pytest.approx(times[1], abs=1e-3)
    assert p.first_t == pytest.approx(times[2], abs=1e-3)
    assert p.last_t == pytest.approx(times[5], abs=1e-3)
    assert p.gone_t == pytest.approx(times[6], abs=1e-3)
    assert len(bus.tag_reads.drain()) == 1  # the read itself, debounced, as before


async def test_a_tag_already_in_the_field_at_the_first_poll_has_no_entry() -> None:
    import asyncio

    bus = Bus()
    poller = RfidPoller(ScriptedReader([True, True, False, False]), InlineWorker("rfid"),
                        RfidConfig(driver="sim"), bus)
    for _ in range(4):
        await poller.poll_once(asyncio.get_running_loop().time())
        await asyncio.sleep(0.01)
    (p,) = bus.tag_passes.drain()
    assert p.before_t is None
