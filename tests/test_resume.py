"""Resume after restart (runtime/resume.py, `[runtime] on_restart`; docs/resume.md).

The journal's view of what was in progress (`progress_of`, `plan_resume`); the start queue
`Journal.open(restart=...)` decides, in its one transaction, for each policy (the
interrupted mission carried on or abandoned, the never-started ones re-queued once, the
config's missions not queued again; a fresh start after a run that ended); the pose
checkpoint's slots (a torn record leaves the one before); the resumed mission machine on
an ideal robot (where it stands, what is left: the delivery, the rest of a wait, the
return, or straight back to the source; never delivered twice); the whole daemon in
process resuming from a journal, a checkpoint and a saved simulated world, and from the
journal alone; and `alpha-n run` as a real process SIGKILLed three times at seeded moments
and restarted on the same state directory (scripts/crash_test.py runs 50 of those), and a
journal whose writer was SIGKILLed mid-write, which opens and is carried on.
"""

from __future__ import annotations

import asyncio
import importlib.util
import json
import math
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from alpha_n_daemon.config import ConfigError, MissionConfig, check_mission
from alpha_n_daemon.drivers.sim.world import SimWorld
from alpha_n_daemon.journal_report import JournalReader, mission_result
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.mission.machine import MissionMachine
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.journal import JOURNAL_FILE, Journal
from alpha_n_daemon.runtime.resume import (
    CHECKPOINT_FILE,
    MIN_SIGMA_HEADING_DEG,
    MIN_SIGMA_M,
    MOTION_AFTER_CHECKPOINT_S,
    SIM_WORLD_FILE,
    Checkpoint,
    Checkpointer,
    Progress,
    RestartRules,
    ResumePlan,
    SlotFile,
    Step,
    plan_resume,
    progress_of,
    read_checkpoint,
    restore_world,
)
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from tests.sim.harness import RELIABLE_SIM, config
from tests.test_mission_machine import Robot, line_floor

REPO = Path(__file__).resolve().parents[1]
AF = MissionConfig(source="A", destination="F", wait_s=30.0)
AC = MissionConfig(source="A", destination="C", wait_s=20.0)


def step(name: str, t: float | None = None, kind: str = "event", wall: float = 0.0,
         **fields: Any) -> Step:
    return Step(kind, name, t, wall, fields)


def at(x: float, y: float, heading_deg: float = 0.0, sigma: float = 0.02) -> dict[str, float]:
    return {"x": x, "y": y, "heading_deg": heading_deg, "sigma_m": sigma}


# --------------------------------------------------------------------------- what was going on


def test_progress_going_on_a_corridor() -> None:
    assert progress_of([]) == Progress()
    steps = [step("queued", kind="state"), step("running", 0.0, "state"),
             step("mission_started", 0.0),
             step("node_verified", 0.1, wall=10.0, node="A", pose=at(0.0, 0.0, -90.0)),
             step("route_planned", 1.0, route=["A", "D", "E", "F"]),
             step("leg_started", 1.0, **{"from": "A", "to": "D", "heading": "S"})]
    p = progress_of(steps)
    assert (p.phase, p.delivered, p.last_node, p.leg) == ("going", False, "A", ("A", "D"))
    assert p.last_pose == pytest.approx((0.0, 0.0, -math.pi / 2))
    assert (p.last_sigma_m, p.verified_wall, p.finished) == (0.02, 10.0, False)
    # the next node verified: standing on it, no corridor until the next leg
    p = progress_of([*steps, step("node_verified", 21.0, wall=12.0, node="D",
                                  pose=at(0.0, -6.0, -90.0))])
    assert (p.last_node, p.leg, p.verified_wall) == ("D", None, 12.0)
    # a relocation found a corridor tag and drives to the corridor's end
    p = progress_of([*steps, step("tag_missed", 30.0, node="D"),
                     step("relocated", 33.0, node="c2-1", pose=at(0.0, -3.0)),
                     step("rejoining_route", 33.0, tag="c2-1", node="D")])
    assert (p.last_node, p.leg, p.phase) == ("c2-1", ("c2-1", "D"), "going")


def test_progress_waiting_and_returning() -> None:
    steps = [step("queued", kind="state"), step("route_planned", 1.0, route=["A", "F"]),
             step("node_verified", 80.0, node="F"), step("delivered", 80.2, node="F")]
    p = progress_of(steps)  # the last transition is the delivery: none of the wait known
    assert (p.phase, p.delivered, p.waited_s) == ("waiting", True, 0.0)
    assert progress_of(steps, crash_t=95.2).waited_s == pytest.approx(15.0)
    p = progress_of([*steps, step("returning", 110.3, node="F", to="A"),
                     step("route_planned", 110.3, route=["F", "A"])], crash_t=130.0)
    assert (p.phase, p.delivered, p.waited_s) == ("returning", True, 0.0)
    done = progress_of([*steps, step("mission_completed", 200.0),
                        step("completed", 200.0, "state")])
    assert done.finished
    # the learned calibration, journaled now and then: the last one is kept
    learned = {"terms": ["ES"], "x": [0.003], "P": [[1e-6]]}
    p = progress_of([*steps, step("calibration", 81.0, **learned)])
    assert p.calibration == learned
    assert Progress.from_fields(p.fields()).calibration == learned  # inherited as it is


def test_progress_of_a_carried_on_mission_inherits_and_keeps_its_mode() -> None:
    first = Progress(phase="waiting", delivered=True, last_node="F", waited_s=10.0,
                     mode=None, restarts=0)
    queued = step("queued", kind="state", resumes="1-x", mode="resume",
                  progress=first.fields())
    # killed again during its search: what it inherited stands (no clock mixed in)
    p = progress_of([queued, step("running", 0.0, "state"), step("resuming", 0.0)],
                    crash_t=4.0)
    assert (p.phase, p.delivered, p.waited_s, p.mode, p.restarts) == \
        ("waiting", True, 10.0, "resume", 1)
    # ... or during what was left of the wait: on this run's clock from its `waiting`
    p = progress_of([queued, step("relocated", 1.0, node="F"),
                     step("waiting", 1.0, wait_s=30.0, waited_s=10.0, waiting_s=20.0)],
                    crash_t=6.0)
    assert p.waited_s == pytest.approx(15.0)
    # one on its way back to the source (return_to_source) plans its route as a return
    back = step("queued", kind="state", mode="return_to_source",
                progress=Progress(phase="going").fields())
    p = progress_of([back, step("relocated", 1.0, node="B")])
    assert (p.phase, p.mode) == ("going", "return_to_source")  # its mode takes it back
    p = progress_of([back, step("returning", 2.0, node="B", to="A"),
                     step("route_planned", 2.0, route=["B", "A"])])
    assert (p.phase, p.mode) == ("returning", "return_to_source")


def test_plan_resume_takes_the_newer_of_the_checkpoint_and_the_journal() -> None:
    progress = Progress(phase="waiting", delivered=True, last_node="F",
                        last_pose=(13.0, -6.0, 0.0), verified_wall=100.0, waited_s=12.0)
    checkpoint = Checkpoint(1, "1-x", "waiting", 95.0, 105.0, 12.98, -6.01, 0.01, 0.01,
                            0.002)
    plan = plan_resume("1-x", progress, "resume", 30.0, checkpoint)
    assert (plan.mode, plan.wait_left_s, plan.pose_from) == ("resume", 18.0, "checkpoint")
    assert plan.pose == (12.98, -6.01, 0.01)
    assert plan.sigma_m == 0.05 and plan.sigma_heading_deg == 2.0  # the floors
    stale = Checkpoint(1, "1-x", "following", 50.0, 99.0, 8.0, -6.0, 0.0, 0.01, 0.002)
    plan = plan_resume("1-x", progress, "return_to_source", 30.0, stale)
    assert (plan.pose_from, plan.pose, plan.mode) == ("journal", (13.0, -6.0, 0.0),
                                                      "return_to_source")
    assert plan_resume("1-x", Progress(mode="resume"), "return_to_source", 30.0,
                       None).mode == "resume"  # carried on before: it keeps its mode


def test_a_checkpoint_taken_in_a_turn_starts_a_restart_uncertain_by_the_turn() -> None:
    # written 20 ms after its estimate, in a turn at 1.5 rad/s: carried on by those 20 ms,
    # its heading sigma grown by MOTION_AFTER_CHECKPOINT_S of the turn (lag and coast)
    turning = Checkpoint(1, "1-x", "following", 50.0, 99.0, 1.0, 2.0, 0.5, 0.01, 0.002,
                         None, yaw_rate_rps=1.5, speed_mps=0.0, age_s=0.02)
    (x, y, theta), sigma, sigma_heading = turning.start()
    assert (x, y) == (1.0, 2.0) and theta == pytest.approx(0.5 + 1.5 * 0.02)
    assert sigma == MIN_SIGMA_M
    assert sigma_heading == pytest.approx(math.degrees(math.hypot(
        0.002, 1.5 * MOTION_AFTER_CHECKPOINT_S)))
    assert sigma_heading > 8.0
    driving = Checkpoint(1, "1-x", "following", 50.0, 99.0, 1.0, 2.0, 0.0, 0.01, 0.002,
                         None, yaw_rate_rps=0.0, speed_mps=0.5, age_s=0.02)
    (x, y, _), sigma, sigma_heading = driving.start()
    assert x == pytest.approx(1.01) and y == 2.0
    assert sigma == pytest.approx(max(MIN_SIGMA_M, math.hypot(0.01, 0.05)))
    assert sigma_heading == MIN_SIGMA_HEADING_DEG
    # an old checkpoint, without the motion: as before
    assert Checkpoint.from_doc({"run": 1, "t": 1.0, "wall": 2.0, "x": 0.0, "y": 0.0,
                                "theta": 0.0, "sigma_m": 0.0, "sigma_heading_rad": 0.0}
                               ).start() == ((0.0, 0.0, 0.0), MIN_SIGMA_M,
                                             MIN_SIGMA_HEADING_DEG)


def test_the_checkpointer_records_the_motion_and_the_world_coasts_on_restore(
        tmp_path) -> None:
    class World:  # what the checkpointer and restore_world use of the simulated world
        t, x, y, theta, motor_tau_s = 0.0, 0.0, 0.0, 0.0, 0.06

        def ground_velocity(self):
            return 0.0, 1.5

        coast = SimWorld.coast

    world = World()
    checkpointer = Checkpointer(tmp_path, 1, world)
    for k in range(3):  # a turn at 1.5 rad/s, estimates 20 ms apart, each 20 ms old
        pose = Pose(0.0, 0.0, 0.03 * k, 0.02 * k)
        checkpointer("1-x", "following", pose, 0.02 * k + 0.02)
    checkpointer.close()
    doc = read_checkpoint(tmp_path)
    assert doc is not None
    assert doc.yaw_rate_rps == pytest.approx(1.5) and doc.age_s == pytest.approx(0.02)
    assert doc.speed_mps == pytest.approx(0.0)
    restored = restore_world(world, tmp_path)
    assert restored is not None
    assert restored[2] == pytest.approx(1.5 * 0.06)  # it turned on as it coasted


# --------------------------------------------------------------------------- the start queue


def rules(policy: str = "resume", missions: tuple[MissionConfig, ...] = (AF, AC),
          checkpoint: Checkpoint | None = None) -> RestartRules:
    cfg = config()
    return RestartRules(policy, missions, lambda raw: check_mission(raw, cfg.map), checkpoint)


def crashed_run(path: Path) -> tuple[Journal, str, str]:
    """A run that queued A -> F and A -> C, delivered at F and was waiting, then died."""
    journal = Journal.open(path, restart=rules())
    assert journal.start is not None and journal.start.continues_run is None
    first, second = (e.id for e in journal.start.entries)
    journal.mission_started(first, 0.0)
    journal.event(first, "route_planned", "info", {"route": ["A", "D", "E", "F"]}, 1.0)
    journal.event(first, "node_verified", "info", {"node": "F", "pose": at(13.0, -6.0)}, 80.0)
    journal.event(first, "delivered", "info", {"node": "F", "waiting_s": 30.0}, 80.2)
    assert journal.close()  # and no run_finished: killed
    return journal, first, second


def transitions(path: Path, mission_id: str) -> list[Any]:
    with JournalReader(path) as reader:
        return reader.transitions(mission_id)


def state_of(path: Path, mission_id: str) -> str:
    with JournalReader(path) as reader:
        mission = reader.mission(mission_id)
        assert mission is not None
        return mission.state


def test_a_fresh_start_queues_the_configs_missions_in_the_journal(tmp_path) -> None:
    path = tmp_path / JOURNAL_FILE
    journal = Journal.open(path, restart=rules())
    start = journal.start
    assert start is not None and start.continues_run is None and start.hold is None
    assert [(e.position, e.mission, e.origin, e.resume) for e in start.entries] == \
        [(0, AF, "config", None), (1, AC, "config", None)]
    first = start.entries[0].id
    journal.mission_started(first, 0.0)  # the seq goes on from `queued`
    journal.mission_finished(first, "completed",
                             MissionResult(first, "A", "F", status="completed"), 9.0)
    journal.run_finished({})
    assert journal.close()
    with JournalReader(path) as reader:
        (run,) = reader.runs()
        assert [(m.id, m.state) for m in reader.missions(run.id)] == \
            [(first, "completed"), (start.entries[1].id, "cancelled")]
    # the run ended (run_finished): the next start is a fresh one, the config's again
    again = Journal.open(path, restart=rules())
    assert again.start is not None and again.start.continues_run is None
    assert [e.mission for e in again.start.entries] == [AF, AC]
    assert again.close()


def test_resume_carries_on_the_interrupted_one_first_then_requeues_once(tmp_path) -> None:
    path = tmp_path / JOURNAL_FILE
    crashed, first, second = crashed_run(path)
    checkpoint = Checkpoint(crashed.run_id, first, "waiting", 92.2, time.time(), 13.01,
                            -6.0, 0.0, 0.012, 0.003)
    journal = Journal.open(path, restart=rules(checkpoint=checkpoint))
    start = journal.start
    assert start is not None and start.continues_run == crashed.run_id
    resumed, requeued = start.entries  # the config's missions are not queued again
    assert resumed.mission == AF and requeued.mission == AC
    plan = resumed.resume
    assert plan is not None and plan.resumes == first and plan.mode == "resume"
    assert (plan.progress.phase, plan.progress.delivered) == ("waiting", True)
    assert plan.wait_left_s == pytest.approx(18.0)  # 12 s of the 30 s wait were done
    assert (plan.pose_from, plan.pose) == ("checkpoint", (13.01, -6.0, 0.0))
    assert requeued.resume is None and requeued.requeued_from == second
    journal.event(resumed.id, "resuming", "warning", {}, 0.0)  # seq 2: no clash
    assert journal.close()
    assert [m.mission_id for m in journal.interrupted] == [first]
    last = transitions(path, first)[-1]
    assert (last.name, last.fields["resumed_as"], last.fields["on_restart"]) == \
        ("interrupted", resumed.id, "resume")
    assert f"carried on as mission {resumed.id}" in last.fields["reason"]
    gone = transitions(path, second)[-1]
    assert (gone.name, gone.fields["requeued_as"]) == ("cancelled", requeued.id)
    queued = transitions(path, resumed.id)[0]
    assert queued.fields["resumes"] == first and queued.fields["progress"]["delivered"]
    assert transitions(path, requeued.id)[0].fields["requeued_from"] == second
    # its report says what happened to it
    with JournalReader(path) as reader:
        row = reader.mission(first)
        assert row is not None
        result = mission_result(row, reader.transitions(first))
    assert result.failure is not None and result.failure.startswith("interrupted: ")
    assert "on_restart = resume" in result.failure


def test_a_start_killed_before_it_ran_anything_is_carried_on_again(tmp_path) -> None:
    """The carrying-on run dies before its executor started anything: the next start
    carries on the same plan (still a resume, still behind nothing), once."""
    path = tmp_path / JOURNAL_FILE
    _, first, second = crashed_run(path)
    second_run = Journal.open(path, restart=rules())
    assert second_run.start is not None
    resumed, requeued = second_run.start.entries
    assert second_run.close()  # killed at once
    third = Journal.open(path, restart=rules())
    assert third.start is not None and third.start.continues_run == second_run.run_id
    again, again_queued = third.start.entries
    assert again.resume is not None and again.resume.progress.delivered
    assert again.resume.progress.restarts == 1 and again.resume.resumes == resumed.id
    assert again_queued.requeued_from == requeued.id and again_queued.resume is None
    assert third.close()
    assert state_of(path, resumed.id) == state_of(path, requeued.id) == "cancelled"
    assert state_of(path, first) == "interrupted" and state_of(path, second) == "cancelled"


def test_return_to_source_and_abandon(tmp_path) -> None:
    path = tmp_path / "a" / JOURNAL_FILE
    crashed_run(path)
    journal = Journal.open(path, restart=rules("return_to_source"))
    assert journal.start is not None
    plan = journal.start.entries[0].resume
    assert plan is not None and plan.mode == "return_to_source" and journal.start.hold is None
    journal.close()

    path = tmp_path / "b" / JOURNAL_FILE
    _, first, second = crashed_run(path)
    journal = Journal.open(path, restart=rules("abandon"))
    start = journal.start
    assert start is not None and start.continues_run is not None
    (requeued,) = start.entries  # the abandoned one is not carried on; the other is kept
    assert requeued.requeued_from == second and requeued.resume is None
    assert start.hold is not None and f"mission {first} was abandoned" in start.hold
    journal.close()
    last = transitions(path, first)[-1]
    assert last.name == "interrupted" and "abandoned (on_restart = abandon)" in \
        last.fields["reason"]


def test_a_mission_that_does_not_fit_the_new_config_is_not_carried_on(tmp_path) -> None:
    path = tmp_path / JOURNAL_FILE
    _, first, second = crashed_run(path)

    def no_f(raw: dict[str, Any]) -> MissionConfig:
        mission = MissionConfig.model_validate(raw)
        if "F" in (mission.source, mission.destination):
            from alpha_n_daemon.config import ConfigProblem

            raise ConfigError("mission", [ConfigProblem("destination", "unknown node 'F'")])
        return mission

    journal = Journal.open(path, restart=RestartRules("resume", (AF,), no_f))
    assert journal.start is not None
    (requeued,) = journal.start.entries
    assert requeued.requeued_from == second
    journal.close()
    reason = transitions(path, first)[-1].fields["reason"]
    assert "not carried on: it does not fit this config (destination: unknown node 'F')" \
        in reason


# --------------------------------------------------------------------------- checkpoints


def test_a_torn_checkpoint_leaves_the_one_before(tmp_path) -> None:
    path = tmp_path / CHECKPOINT_FILE
    assert SlotFile.read(path) is None
    slots = SlotFile(path)
    for i in range(3):
        slots.write({"i": i})
    assert SlotFile.read(path) == {"i": 2}
    slots.close()
    data = bytearray(path.read_bytes())
    newest = (3 % 2) * SlotFile.SLOT
    data[newest + 22] ^= 0xFF  # a write cut short: its checksum fails
    path.write_bytes(bytes(data))
    assert SlotFile.read(path) == {"i": 1}
    again = SlotFile(path)  # the numbering goes on after the newest intact record
    again.write({"i": 9})
    assert SlotFile.read(path) == {"i": 9}
    with pytest.raises(ValueError, match="too long"):
        again.write({"x": "y" * 1100})
    again.close()
    path.write_bytes(b"garbage" * 10)
    assert SlotFile.read(path) is None and read_checkpoint(tmp_path) is None


def _localizer(cfg: Any) -> Any:
    from alpha_n_daemon.localization.pose_filter import GyroModel
    from alpha_n_daemon.messages import Pose
    from alpha_n_daemon.runtime.bus import Bus
    from alpha_n_daemon.tasks.localization import Localizer

    floor_map = FloorMap.from_config(cfg.map)
    return Localizer(Bus(), floor_map, Pose(0.0, 0.0, 0.0, 0.0), 1e-4,
                     cfg.robot.track_width_m, cfg.rfid, cfg.localization,
                     GyroModel.from_config(cfg.imu), 0.01)


def test_the_learned_calibration_is_carried_over_not_the_gyros_bias() -> None:
    from alpha_n_daemon.localization.pose_filter import BG, EB, ED, ES, KG
    from alpha_n_daemon.runtime.resume import calibration_of, restore_calibration

    cfg = config()
    learned = _localizer(cfg)
    f = learned.filter.best
    f.x[[ES, ED, EB, BG, KG]] = [0.003, 0.002, 0.01, 0.0004, 0.009]
    f.P[ES, ES], f.P[ES, EB] = 1e-6, 2e-7
    f.P[EB, ES] = 2e-7
    saved = json.loads(json.dumps(calibration_of(learned)))  # as the checkpoint keeps it
    fresh = _localizer(cfg)
    assert restore_calibration(fresh, saved) == ["ES", "ED", "EB", "KG"]
    g = fresh.filter.best
    assert list(g.x[[ES, ED, EB, KG]]) == pytest.approx([0.003, 0.002, 0.01, 0.009])
    assert g.x[BG] == 0.0  # the bias: measured again while the robot stands
    assert (g.P[ES, ES], g.P[ES, EB], g.P[EB, ES]) == pytest.approx((1e-6, 2e-7, 2e-7))
    assert (g.P[0, ES], g.P[ES, 0]) == (0.0, 0.0)  # uncorrelated with the new pose
    # a filter that does not estimate the wheels' errors (calibrate_online = false) keeps
    # them at zero; a record of another layout changes nothing
    fixed = _localizer(config({"localization": {"calibrate_online": False}}))
    assert restore_calibration(fixed, saved) == ["KG"]
    assert fixed.filter.best.x[ES] == 0.0
    assert restore_calibration(fresh, {"terms": ["ES"], "x": [1.0, 2.0], "P": [[1]]}) == []


# --------------------------------------------------------------------------- the machine


def resumed_machine(plan: ResumePlan, x: float, theta: float = 0.0, **extra: Any
                    ) -> tuple[MissionMachine, Robot]:
    """The line floor (A -4- B -4- C, 1 m cells) on an ideal robot standing at (x, 0)."""
    cfg = config(line_floor(**extra))
    floor_map = FloorMap.from_config(cfg.map)
    machine = MissionMachine(cfg, floor_map, cfg.missions[0], "2-resumed", resume=plan)
    robot = Robot(cfg, floor_map)
    robot.x, robot.theta = x, theta
    return machine, robot


def names(robot: Robot) -> list[str]:
    return [e.name for s in robot.steps for e in s.events]


def fields(robot: Robot, name: str) -> list[dict[str, Any]]:
    return [e.fields for s in robot.steps for e in s.events if e.name == name]


def plan(phase: str, delivered: bool = False, leg: tuple[str, str] | None = None,
         last: str | None = None, mode: str = "resume", wait_left: float = 0.0
         ) -> ResumePlan:
    return ResumePlan("1-old", mode, Progress(phase=phase, delivered=delivered,
                                               last_node=last, leg=leg), wait_left)


def test_resume_on_the_way_finds_the_nearest_tag_then_delivers_once() -> None:
    machine, robot = resumed_machine(plan("going", leg=("A", "B"), last="A"), x=2.6)
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    (search,) = fields(robot, "resume_search")
    assert search["around"] == "B"  # nearer than A
    assert robot.resets == ["B"]  # the scan read B: the pose re-seated there
    assert r.route == ["B", "C"] and r.return_route == ["C", "B", "A"]
    assert names(robot).count("delivered") == 1 and "waiting" not in names(robot)
    assert (robot.x, robot.y) == pytest.approx((0.0, 0.0), abs=0.05)


def resumed_on_a(sigma_heading_deg: float, readable: Any) -> tuple[MissionMachine, Robot]:
    """A mission carried on from A towards B (corridor tags every 2 m, no return), on an
    ideal robot whose estimate's heading is `sigma_heading_deg` uncertain, run to its end."""
    machine, robot = resumed_machine(plan("going", leg=("A", "B"), last="A"), x=0.0,
                                     map={"tag_spacing_m": 2.0},
                                     mission={"return_to_source": False})
    robot.cov = (1e-4, 0.0, 1e-4, 0.0, 0.0, math.radians(sigma_heading_deg) ** 2)
    robot.readable = readable
    robot.run(machine)
    return machine, robot


def test_resumed_with_the_heading_unknown_it_searches_for_a_missed_corridor_tag() -> None:
    # killed in a turn: the restart's scan finds A, but one tag gives no heading; the
    # first corridor tag passed unread is searched for (its read and A's fix the heading)
    machine, robot = resumed_on_a(5.0, lambda tag, m: tag != "c0-1" or m.phase == "relocating")
    r = machine.result
    assert r.status == "completed", r.failure
    assert r.corridor_tags_missed == ["c0-1"]
    assert [s["missed"] for s in r.relocation_scans] == ["A", "c0-1"]  # restart, then it
    assert r.relocation_scans[1]["found"] == "c0-1"
    (miss,) = fields(robot, "corridor_tag_missed")
    assert miss["searching"] and miss["detail"].startswith("searching for it")
    # known to 2.5 deg: driven past, as in any mission
    machine, robot = resumed_on_a(2.5, lambda tag, m: tag != "c0-1")
    assert machine.result.status == "completed"
    assert [s["missed"] for s in machine.result.relocation_scans] == ["A"]


def test_a_corridor_tag_searched_for_and_not_found_is_driven_past() -> None:
    # a corridor tag is never required (it may be gone): one sweep, then on
    machine, robot = resumed_on_a(5.0, lambda tag, m: tag != "c0-1")
    r = machine.result
    assert r.status == "completed", r.failure
    assert r.relocation_scans[1]["missed"] == "c0-1" and r.relocation_scans[1]["found"] is None
    (gave_up,) = fields(robot, "corridor_search_gave_up")
    assert gave_up["tag"] == "c0-1" and gave_up["rounds"] == 1
    assert r.visited[-2:] == ["B", "C"]  # on to the corridor's end, and the destination


def test_resume_while_waiting_waits_what_is_left_and_never_delivers_again() -> None:
    machine, robot = resumed_machine(plan("waiting", delivered=True, last="C",
                                          wait_left=2.0), x=8.0)
    robot.run(machine)
    r = machine.result
    assert r.status == "completed", r.failure
    assert "delivered" not in names(robot)
    (waiting,) = fields(robot, "waiting")
    assert (waiting["waited_s"], waiting["waiting_s"]) == (3.0, 2.0)  # of the 5 s wait
    assert robot.resets == ["C"]  # it stood on C's tag: read while it settled
    assert r.route == [] and r.return_route == ["C", "B", "A"]
    stood = [s for s, p in zip(robot.steps, _phases(machine, robot), strict=False)
             if p == "waiting"]
    assert len(stood) * 0.05 == pytest.approx(2.0, abs=0.15)


def _phases(machine: MissionMachine, robot: Robot) -> list[str]:
    again = MissionMachine(machine.cfg, machine.map, machine.mission, "again",
                           resume=machine.resume)
    shadow = Robot(robot.cfg, robot.map)
    shadow.x, shadow.y, shadow.theta = 8.0, 0.0, 0.0
    out = []
    while True:
        s = again.step(shadow.inputs(again))
        out.append(again.phase)
        if s.finished:
            return out
        shadow.move(s.wheel_rpm)


def test_resume_on_the_way_back_only_returns() -> None:
    machine, robot = resumed_machine(plan("returning", delivered=True, leg=("C", "B"),
                                          last="C"), x=5.5, theta=math.pi)
    robot.run(machine)
    r = machine.result
    assert r.status == "completed" and "delivered" not in names(robot)
    assert r.route == [] and r.return_route == ["B", "A"]
    assert fields(robot, "resume_search")[0]["around"] == "B"


def test_return_to_source_takes_an_undelivered_item_back() -> None:
    machine, robot = resumed_machine(plan("going", leg=("B", "C"), last="B",
                                          mode="return_to_source"), x=6.5)
    robot.run(machine)
    r = machine.result
    assert r.status == "cancelled" and "delivered" not in names(robot)
    assert r.failure == ("not delivered: taken back to its source after a restart "
                         "(on_restart = return_to_source)")
    assert r.return_route[-1] == "A" and (robot.x, robot.y) == pytest.approx((0, 0), abs=0.05)
    # delivered already: taken back, the mission is done
    machine, robot = resumed_machine(plan("waiting", delivered=True, last="C",
                                          mode="return_to_source", wait_left=4.0), x=8.0)
    robot.run(machine)
    assert machine.result.status == "completed" and "waiting" not in names(robot)


def test_a_one_way_mission_delivered_has_only_its_wait_left() -> None:
    machine, robot = resumed_machine(plan("waiting", delivered=True, last="C",
                                          wait_left=1.0), x=8.0,
                                     mission={"return_to_source": False})
    robot.run(machine)
    assert machine.result.status == "completed" and "returning" not in names(robot)
    assert (robot.x, robot.y) == pytest.approx((8.0, 0.0), abs=0.05)  # never moved


def test_killed_while_verifying_its_source_it_searches_there() -> None:
    machine, robot = resumed_machine(plan("starting"), x=0.3)
    robot.run(machine)
    assert machine.result.status == "completed"
    assert fields(robot, "resume_search")[0]["around"] == "A"
    assert names(robot).count("delivered") == 1


# --------------------------------------------------------------------------- the daemon


def run_virtual(daemon: Daemon) -> int:
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(daemon.run())


def killed_on_corridor(state: Path, checkpoint: bool) -> tuple[str, tuple[float, float]]:
    """A run that died 2.4 m down the corridor D -> E of the shipped floor (A -> F,
    delivered: no): its journal, its pose checkpoint (optional) and its simulated world."""
    journal = Journal.open(state / JOURNAL_FILE, restart=rules(missions=(
        MissionConfig(source="A", destination="F", wait_s=5.0),)))
    assert journal.start is not None
    (entry,) = journal.start.entries
    journal.mission_started(entry.id, 0.0)
    journal.event(entry.id, "route_planned", "info", {"route": ["A", "D", "E", "F"]}, 1.0)
    journal.event(entry.id, "node_verified", "info",
                  {"node": "D", "pose": at(0.0, -6.0, -90.0)}, 21.0)
    journal.event(entry.id, "leg_started", "debug", {"from": "D", "to": "E"}, 22.0)
    journal.event(entry.id, "calibration", "debug", {
        "terms": ["ES", "ED"], "x": [0.0, 0.0], "P": [[1e-6, 0.0], [0.0, 1e-6]]}, 22.0)
    assert journal.close()
    truth = (2.4, -6.03)
    SlotFile(state / SIM_WORLD_FILE).write({"run": journal.run_id, "t": 30.0, "wall": 0.0,
                                            "x": truth[0], "y": truth[1], "theta": 0.01})
    if checkpoint:
        SlotFile(state / CHECKPOINT_FILE).write({
            "run": journal.run_id, "mission": entry.id, "phase": "following", "t": 30.0,
            "wall": time.time(), "x": 2.41, "y": -6.0, "theta": 0.0, "sigma_m": 0.02,
            "sigma_heading_rad": 0.005,
            "calibration": {"terms": ["ES"], "x": [0.0], "P": [[1e-6]]}})
    return entry.id, truth


@pytest.mark.parametrize("with_checkpoint", [True, False])
def test_the_daemon_resumes_where_the_simulated_robot_stood(tmp_path, with_checkpoint,
                                                            all_logs) -> None:
    state = tmp_path / "state"
    first, truth = killed_on_corridor(state, with_checkpoint)
    cfg = config(RELIABLE_SIM, {"missions": [{"source": "A", "destination": "F",
                                              "wait_s": 5.0}]})
    journal = Journal.open(state / JOURNAL_FILE, restart=RestartRules(
        "resume", cfg.missions, lambda raw: check_mission(raw, cfg.map),
        read_checkpoint(state)))
    daemon = Daemon(cfg, journal=journal)
    assert run_virtual(daemon) == 0
    assert daemon.executor is not None
    (result,) = daemon.executor.results
    assert result.status == "completed", result.failure
    restored = [e for e in all_logs if e["event"] == "sim_world_restored"]
    assert [(e["x"], e["y"]) for e in restored] == [truth]
    start = next(e for e in all_logs if e["event"] == "start_pose_from_restart")
    assert start["source"] == ("checkpoint" if with_checkpoint else "journal")
    restored_terms = [e["terms"] for e in all_logs if e["event"] == "calibration_restored"]
    # the checkpoint's calibration, else the journal's last (a power cut lost the page)
    assert restored_terms == ([["ES"]] if with_checkpoint else [["ES", "ED"]])
    if not with_checkpoint:  # from D, along D-E (5 m): its scan must cover the corridor
        assert (start["x"], start["y"]) == (0.0, -6.0)
        assert start["sigma_m"] == pytest.approx(5 / 3, abs=1e-3)
    # the true trajectory starts where the killed robot stood, not at the source
    assert (result.trajectory["true_x"][0], result.trajectory["true_y"][0]) == \
        pytest.approx(truth, abs=0.01)
    assert result.visited[0] != "A" and result.visited[-1] == "A"
    assert result.route[-1] == "F" and result.return_route[-1] == "A"
    with JournalReader(state / JOURNAL_FILE) as reader:
        mission = reader.mission(result.mission_id)
        assert mission is not None and mission.state == "completed"
        events = [t.name for t in reader.transitions(result.mission_id)]
        assert reader.mission(first).state == "interrupted"  # type: ignore[union-attr]
    assert events.count("delivered") == 1 and "resume_search" in events


def test_abandon_leaves_the_robot_where_it_stood(tmp_path, all_logs) -> None:
    state = tmp_path / "state"
    first, truth = killed_on_corridor(state, checkpoint=True)
    cfg = config(RELIABLE_SIM, {"runtime": {"on_restart": "abandon"}})
    journal = Journal.open(state / JOURNAL_FILE, restart=RestartRules(
        "abandon", cfg.missions, lambda raw: check_mission(raw, cfg.map),
        read_checkpoint(state)))
    assert journal.start is not None and journal.start.entries == []
    daemon = Daemon(cfg, journal=journal)
    assert run_virtual(daemon) == 0  # nothing ran (no control API: nobody to ask)
    assert daemon.executor is not None and daemon.executor.results == []
    held = [e for e in all_logs if e["event"] == "queue_held"]
    assert held and held[0]["by"] == "restart"
    assert not any(e["event"] == "mission_started" for e in all_logs)


# --------------------------------------------------------------------------- real processes


def _crash_module() -> Any:
    spec = importlib.util.spec_from_file_location("crash_test", REPO / "scripts" /
                                                  "crash_test.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["crash_test"] = module
    spec.loader.exec_module(module)
    return module


def test_three_sigkills_at_seeded_moments_then_every_mission_completes_once(tmp_path) -> None:
    """`alpha-n run` killed three times (virtual moments drawn with a seed; the daemon
    kills itself there, so the kills land on the same simulated instants on any machine)
    and restarted on the same state directory each time, then left to finish."""
    crash = _crash_module()
    rng = random.Random(14)
    cfg = crash.write_config(tmp_path, 7, "resume")
    state, log = tmp_path / "state", tmp_path / "daemon.log"
    moments = sorted(round(rng.uniform(5.0, 100.0), 1) for _ in range(3))
    kills = []
    for moment in moments:
        kill = crash.run_and_kill(cfg, state, crash.Kill("exact", moment), log)
        assert kill.killed, kill
        assert crash.journal_opens(state / JOURNAL_FILE)
        code, out = crash.report_json(state)  # the killed run rebuilt from its journal
        assert code == 0 and json.loads(out)["missions"], out
        kills.append(kill)
    report = tmp_path / "report.json"
    final = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "run", "--config",
                            str(cfg), "--report", str(report), "--log-format", "json"],
                           capture_output=True, text=True, cwd=REPO, timeout=240)
    assert final.returncode == 0, final.stdout[-3000:]
    chains, fresh, problems = crash.chains(state)
    assert problems == [] and fresh == 0
    assert [c.final_state for c in chains] == ["completed", "completed"], chains
    assert [c.delivered for c in chains] == [1, 1]
    code, out = crash.report_json(state)
    assert code == 0 and out == report.read_text()
    home = crash.at_home(state)
    assert home is not None and home < crash.HOME_TOLERANCE_M


WRITER = """
import sys, types
from alpha_n_daemon.runtime.journal import Journal
path = sys.argv[1]
m = lambda s, d: types.SimpleNamespace(source=s, destination=d, wait_s=30.0,
                                       return_to_source=True, start_heading=None)
journal = Journal.open(path, on_commit=lambda n: print(n, flush=True))
journal.mission_queued("1-w", 0, m("A", "F"))
journal.mission_queued("2-w", 1, m("A", "C"))
journal.mission_started("1-w", 0.0)
journal.event("1-w", "route_planned", "info", {"route": ["A", "D", "E", "F"]}, 1.0)
i = 0
while True:
    i += 1
    journal.event("1-w", "node_verified", "info",
                  {"node": "D", "pose": {"x": 0.0, "y": -6.0, "heading_deg": -90.0,
                                         "sigma_m": 0.02}, "blob": "x" * (i % 900)}, float(i))
    journal.event("1-w", "leg_started", "debug", {"from": "D", "to": "E"}, float(i))
    if journal.pending > 2000:
        import time; time.sleep(0.0005)
"""


@pytest.mark.parametrize("seed", [0, 1])
def test_a_kill_during_a_journal_write_leaves_one_that_opens_and_carries_on(
        tmp_path, seed) -> None:
    path = tmp_path / JOURNAL_FILE
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip().isdigit()
        time.sleep(random.Random(seed).uniform(0.05, 0.4))  # commits all the while
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL
    journal = Journal.open(path, restart=rules())  # the next start
    start = journal.start
    assert start is not None and start.continues_run is not None
    resumed, requeued = start.entries
    assert resumed.resume is not None and resumed.resume.resumes == "1-w"
    assert requeued.requeued_from == "2-w"
    assert journal.close()
    with JournalReader(path) as reader:
        (verdict,) = reader._conn.execute("PRAGMA integrity_check").fetchone()
        assert verdict == "ok"
        written = reader.transitions("1-w")
    assert [t.seq for t in written] == list(range(1, len(written) + 1))
    last = written[-2]  # (the last is the `interrupted` this start wrote)
    assert last.name in ("node_verified", "leg_started")
    progress = resumed.resume.progress  # on the corridor, or standing on D
    assert (progress.last_node, progress.leg) == \
        ("D", ("D", "E") if last.name == "leg_started" else None)
