"""The mission state machine alone: no asyncio, no simulated world, no localizer.

A small kinematic stand-in drives it: the wheel command of each step moves an ideal robot
for one control period, and a tag is read when the antenna comes within range of it, as
each test's floor decides. Transition by transition: settling, the source check, the
route, corridor tags, a missed node tag and its relocation (with the pose reset it asks
for), a lost robot, a blocked path, the wait and the return.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import pytest

from alpha_n_daemon.messages import NodeObservation, ObstacleReport, PathState, Pose, TagEvent
from alpha_n_daemon.mission.machine import MissionInputs, MissionMachine, MissionStep
from alpha_n_daemon.navigation.kinematics import twist_from_wheel_rpm
from alpha_n_daemon.planning import FloorMap
from tests.sim.harness import config

PERIOD = 0.05
COV = (1e-4, 0.0, 1e-4, 0.0, 0.0, 1e-5)  # a confident estimate: 1 cm, 0.2 degrees


def line_floor(**extra) -> dict:
    """A -4- B -4- C in a row (1 m cells), B-D a side corridor."""
    return {"map": {"cell_size_m": 1.0, "corridor_width_m": 1.2, "tag_spacing_m": None,
                    **extra.pop("map", {}),
                    "nodes": [{"id": "A", "row": 0, "col": 0}, {"id": "B", "row": 0, "col": 4},
                              {"id": "C", "row": 0, "col": 8}, {"id": "D", "row": 4, "col": 4}],
                    "edges": [{"from": "A", "to": "B"}, {"from": "B", "to": "C"},
                              {"from": "B", "to": "D"}]},
            "missions": [{"source": "A", "destination": "C", "wait_s": 5.0,
                          **extra.pop("mission", {})}],
            "runtime": {"avoid_obstacles": False, **extra.pop("runtime", {})}, **extra}


class Robot:
    """An ideal robot under the machine: it moves exactly as commanded; `readable(tag,
    machine)` decides whether a tag within range is read."""

    def __init__(self, cfg, floor_map: FloorMap,
                 readable: Callable[[str, MissionMachine], bool] = lambda t, m: True,
                 path: PathState = PathState.CLEAR):
        self.cfg, self.map = cfg, floor_map
        self.x, self.y = floor_map.position_m(cfg.missions[0].source)
        self.theta = 0.0
        self.t = 0.0
        self.travelled = 0.0
        self.readable = readable
        self.path = path
        self.in_range: dict[str, float] = {}  # tag -> when it was last published
        self.resets: list[str] = []
        self.steps: list[MissionStep] = []
        self.phases: list[str] = []
        self.cov = COV  # the estimate's covariance the machine is shown

    def tags(self) -> list[tuple[str, float, float]]:
        out = [(n.id, *self.map.position_m(n.id)) for n in self.map.nodes if n.tagged]
        return out + [(t.id, t.x, t.y) for t in self.map.corridor_tags]

    def observations(self, machine: MissionMachine) -> tuple[NodeObservation, ...]:
        seen = []
        r = self.cfg.rfid.read_range_m
        for tag_id, x, y in self.tags():
            near = math.hypot(x - self.x, y - self.y) <= r
            if not near:
                self.in_range.pop(tag_id, None)
                continue
            # like the RFID task: on entering the field, then once a second while resting
            due = self.in_range.get(tag_id, -math.inf) + self.cfg.rfid.debounce_s
            if self.t >= due and self.readable(tag_id, machine):
                seen.append(NodeObservation(TagEvent("00", tag_id, None, self.t), True, 0.0,
                                            "fixed"))
                self.in_range[tag_id] = self.t
            self.in_range.setdefault(tag_id, -math.inf)
        return tuple(seen)

    def inputs(self, machine: MissionMachine) -> MissionInputs:
        report = ObstacleReport(self.path, None, (), self.t, 0.0, self.t)
        return MissionInputs(self.t, Pose(self.x, self.y, self.theta, self.t, self.cov,
                                          self.travelled),
                             (0.0, 0.0), report, self.observations(machine), self.travelled)

    def move(self, rpm: tuple[float, float]) -> None:
        robot = self.cfg.robot
        v, w = twist_from_wheel_rpm(rpm[0], rpm[1], robot.wheel_diameter_m, robot.track_width_m)
        for _ in range(10):
            dt = PERIOD / 10
            self.x += v * math.cos(self.theta) * dt
            self.y += v * math.sin(self.theta) * dt
            self.theta = math.atan2(math.sin(self.theta + w * dt), math.cos(self.theta + w * dt))
            self.travelled += abs(v) * dt
        self.t += PERIOD

    def run(self, machine: MissionMachine, limit_s: float = 2000.0) -> MissionStep:
        while self.t < limit_s:
            step = machine.step(self.inputs(machine))
            self.steps.append(step)
            if not self.phases or self.phases[-1] != machine.phase:
                self.phases.append(machine.phase)
            if step.pose_reset is not None:
                self.resets.append(step.pose_reset.tag_id)
            if step.finished:
                return step
            self.move(step.wheel_rpm)
        raise AssertionError(f"mission still running at {limit_s} s: {machine.phase}")


def machine_for(raw: dict) -> tuple[MissionMachine, Robot, FloorMap]:
    cfg = config(raw)
    floor_map = FloorMap.from_config(cfg.map)
    machine = MissionMachine(cfg, floor_map, cfg.missions[0], "1-test")
    return machine, Robot(cfg, floor_map), floor_map


def events(robot: Robot) -> list[str]:
    return [e.name for step in robot.steps for e in step.events]


def test_a_mission_settles_verifies_delivers_waits_and_returns() -> None:
    machine, robot, _ = machine_for(line_floor())
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    assert robot.phases == ["verifying_source", "following", "waiting",
                            "returning", "following", "done"]
    assert r.route == ["A", "B", "C"] and r.return_route == ["C", "B", "A"]
    assert r.visited == ["A", "B", "C", "B", "A"]
    assert r.tags_expected == r.tags_first_pass == 4  # the source's check is not a pass
    names = events(robot)
    assert names[0] == "mission_started" and names[-1] == "mission_completed"
    assert names.index("delivered") < names.index("mission_completed")
    # the wait: stopped for wait_s at the destination
    waiting = [s for s, p in zip(robot.steps, _phase_per_step(machine, robot)) if p == "waiting"]
    assert all(s.wheel_rpm == (0.0, 0.0) for s in waiting)
    assert len(waiting) * PERIOD == pytest.approx(5.0, abs=0.15)
    assert (robot.x, robot.y) == pytest.approx((0.0, 0.0), abs=0.05)


def _phase_per_step(machine: MissionMachine, robot: Robot) -> list[str]:
    """Re-run the same mission and note the phase at every step."""
    again = MissionMachine(machine.cfg, machine.map, machine.mission, "again")
    shadow = Robot(robot.cfg, robot.map)
    phases = []
    while True:
        step = again.step(shadow.inputs(again))
        phases.append(again.phase)
        if step.finished:
            return phases
        shadow.move(step.wheel_rpm)


def test_a_missed_node_tag_starts_a_search_that_resets_the_pose_and_replans() -> None:
    machine, robot, _ = machine_for(line_floor(mission={"return_to_source": False}))
    passes = {"B": 0}

    def readable(tag: str, m: MissionMachine) -> bool:
        if tag != "B":
            return True
        passes["B"] += 1
        return m.phase == "relocating"  # unreadable while driving over it

    robot.readable = readable
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    assert r.tags_missed == ["B"] and r.relocations == 1
    assert robot.resets == ["B"]  # the localizer is told where the robot is
    (scan,) = r.relocation_scans
    assert scan["missed"] == "B" and scan["found"] == "B"
    assert r.replans == [["B", "C"]]
    names = events(robot)
    assert names.index("tag_missed") < names.index("relocated") < names.index("delivered")


def test_a_robot_that_finds_no_tag_in_75_s_is_lost() -> None:
    machine, robot, _ = machine_for(line_floor())
    robot.readable = lambda tag, m: tag != "B"
    robot.run(machine)
    r = machine.result
    assert r.status == "failed" and r.failure.startswith("lost: no tag read in a 75 s")
    (scan,) = r.relocation_scans
    assert scan["found"] is None and scan["scan_s"] >= 75.0
    # the search never spun the wheels slower than the paper's 200 RPM while sweeping
    sweep = [max(abs(s.wheel_rpm[0]), abs(s.wheel_rpm[1])) for s in robot.steps[-200:]]
    assert max(sweep) >= 199.0


def test_a_missed_corridor_tag_is_counted_and_the_robot_drives_on() -> None:
    raw = line_floor(map={"tag_spacing_m": 2.0}, mission={"return_to_source": False})
    machine, robot, floor_map = machine_for(raw)
    corridor_tags = [t.id for t in floor_map.corridor_tags]
    assert corridor_tags == ["c0-1", "c1-1", "c2-1"]
    robot.readable = lambda tag, m: tag != "c1-1"
    robot.run(machine)
    r = machine.result
    assert r.status == "completed" and r.relocations == 0
    assert r.corridor_tags_missed == ["c1-1"] and r.tags_missed == []
    assert r.tags_expected == 4 and r.tags_first_pass == 3  # c0-1, B, c1-1 (missed), C
    assert r.visited == ["A", "B", "C"]


def test_an_ordinary_mission_drives_past_a_missed_corridor_tag_however_unsure() -> None:
    # 5 deg of heading sigma is a robot without a gyro after a turn-around: it drives on
    # (only a mission carried on after a restart searches: tests/test_resume.py)
    raw = line_floor(map={"tag_spacing_m": 2.0}, mission={"return_to_source": False})
    machine, robot, _ = machine_for(raw)
    robot.cov = COV[:5] + (math.radians(5.0) ** 2,)
    robot.readable = lambda tag, m: tag != "c0-1"
    robot.run(machine)
    r = machine.result
    assert r.status == "completed" and r.relocations == 0
    assert r.corridor_tags_missed == ["c0-1"]


def test_a_scan_that_finds_a_corridor_tag_rejoins_the_route_at_its_nearer_end() -> None:
    raw = line_floor(map={"tag_spacing_m": 1.0}, mission={"return_to_source": False})
    machine, robot, _ = machine_for(raw)
    # C's tag answers only once the robot comes back to it from a corridor tag: the first
    # pass and the search around C miss it, the search reaches the corridor tag 1 m back
    robot.readable = lambda tag, m: tag != "C" or m.phase == "rejoining"
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    assert r.tags_missed == ["C"]
    (scan,) = r.relocation_scans
    assert scan["found"] == "c1-3" and scan["searched_m"] >= 1.0  # the rectangle grew
    assert robot.resets == ["c1-3"]
    rejoin = [e for s in robot.steps for e in s.events if e.name == "rejoining_route"]
    assert [e.fields["node"] for e in rejoin] == ["C"]  # 1 m back to C, not 3 m to B
    assert r.visited[-2:] == ["c1-3", "C"]


def test_a_blocked_path_stops_the_robot_and_fails_after_the_timeout() -> None:
    machine, robot, _ = machine_for(line_floor(runtime={"blocked_timeout_s": 10.0}))
    robot.path = PathState.BLOCKED
    robot.run(machine)
    r = machine.result
    assert r.status == "failed" and "path blocked for more than 10 s" in r.failure
    moving = [s for s in robot.steps if s.wheel_rpm != (0.0, 0.0)]
    assert not moving  # never moved: blocked from the start
    assert r.blocked_s == pytest.approx(10.0, abs=0.2)


def test_the_mission_timeout_fails_a_mission_that_takes_too_long() -> None:
    machine, robot, _ = machine_for(line_floor(runtime={"mission_timeout_s": 20.0}))
    robot.run(machine)
    assert machine.result.status == "failed"
    assert "longer than 20 s" in machine.result.failure


def test_abort_closes_the_report_as_interrupted() -> None:
    machine, robot, _ = machine_for(line_floor())
    for _ in range(100):
        robot.move(machine.step(robot.inputs(machine)).wheel_rpm)
    machine.abort("interrupted: the daemon was stopped", robot.t, robot.travelled)
    assert machine.result.status == "failed"
    assert machine.result.sim_time_s == pytest.approx(robot.t, abs=PERIOD)
    assert machine.step(robot.inputs(machine)).finished


class AmbiguousAfterPass(Robot):
    """Drives `BIAS` right of where it believes until it passes `tag`; once out of the
    tag's field it knows where it is, but the mirror image across the tag's line stays in
    the running as the pose's rival (as the localizer's hypotheses publish it) until the
    tag is read again."""

    BIAS = 0.03

    def __init__(self, cfg, floor_map: FloorMap, tag: str):
        super().__init__(cfg, floor_map)
        self.tag = tag
        self.tag_y = floor_map.tag_position_m(tag)[1]
        self.stage = "before"  # -> "in field" -> "ambiguous" -> "settled"

    def observations(self, machine: MissionMachine) -> tuple[NodeObservation, ...]:
        seen = super().observations(machine)
        read = any(o.tag.node_id == self.tag for o in seen)
        if self.stage == "before" and read:
            self.stage = "in field"
        elif self.stage == "in field" and self.tag not in self.in_range:
            self.stage = "ambiguous"  # the pass ended: the localizer split
        elif self.stage == "ambiguous" and read:
            self.stage = "settled"  # the back pass told the sides apart
        return seen

    def inputs(self, machine: MissionMachine) -> MissionInputs:
        inp = super().inputs(machine)
        pose = inp.pose
        if self.stage in ("before", "in field"):
            pose = dataclasses.replace(pose, y=pose.y + self.BIAS)
        elif self.stage == "ambiguous":
            pose = dataclasses.replace(pose, rival=(pose.x, 2 * self.tag_y - pose.y,
                                                    -pose.theta))
        return dataclasses.replace(inp, pose=pose)


def probing_robot(**localization) -> tuple[MissionMachine, AmbiguousAfterPass]:
    raw = line_floor(map={"tag_spacing_m": 2.0}, mission={"return_to_source": False},
                     localization=localization)
    cfg = config(raw)
    floor_map = FloorMap.from_config(cfg.map)
    machine = MissionMachine(cfg, floor_map, cfg.missions[0], "1-test")
    return machine, AmbiguousAfterPass(cfg, floor_map, "c0-1")


def test_an_ambiguous_side_is_settled_by_backing_over_the_tag() -> None:
    machine, robot = probing_robot()
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    assert robot.stage == "settled"  # the back line crossed the tag's field
    assert r.side_probes == 1
    assert "probing_side" in robot.phases
    (probe,) = [e for s in robot.steps for e in s.events if e.name == "side_probe"]
    assert probe.fields["tag"] == "c0-1"
    best, rival = probe.fields["offsets_m"]
    assert abs(best) < abs(rival)  # the likelier side passes the tag closer
    # it backed (both wheels turning backwards) and did so slowly
    backing = [s.wheel_rpm for s in robot.steps if s.wheel_rpm[0] < 0 and s.wheel_rpm[1] < 0]
    assert backing
    # the re-read is not a second corridor tag, nor a miss
    assert r.tags_first_pass == r.tags_expected and r.corridor_tags_missed == []
    assert r.visited == ["A", "B", "C"]


def test_no_probe_when_side_probes_are_off() -> None:
    machine, robot = probing_robot(side_probe=False)
    robot.run(machine)
    assert machine.result.status == "completed"
    assert machine.result.side_probes == 0 and "probing_side" not in robot.phases
    assert robot.stage == "ambiguous"
