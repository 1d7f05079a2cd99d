"""The path executor: the asyncio glue around the mission state machine (mission/machine.py).

Every control period it gathers the machine's inputs from the bus (pose, measured wheel
speeds, the newest obstacle report, the tag reads since last time), steps the machine,
and publishes what comes out: the wheel command (every period, so the speed loop's
watchdog sees a live executor), the events as log lines, a pose reset for the localizer.
Missions run one after the other; each one's report is listed from its start, so a
stopped daemon still reports it. With a journal (runtime/journal.py) every mission is
recorded as queued, started and finished, and every event of the machine as a transition,
as it happens (handed to the journal's thread: nothing here waits on the disk).
"""

from __future__ import annotations

import asyncio
import uuid
from typing import TYPE_CHECKING, Protocol

import structlog

from alpha_n_daemon.config import AlphaNConfig, MissionConfig
from alpha_n_daemon.driving.avoidance import ObstacleAvoider
from alpha_n_daemon.messages import Pose, WheelCommand
from alpha_n_daemon.mission.machine import MissionInputs, MissionMachine, MissionStep
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.mission_track import MissionTrack
from alpha_n_daemon.navigation.kinematics import twist_from_wheel_rpm
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.logging import MissionContext

if TYPE_CHECKING:
    from alpha_n_daemon.runtime.journal import Journal

__all__ = ["MissionObserver", "PathExecutor"]

log = structlog.get_logger("executor")


class MissionObserver(Protocol):
    """Something that measures a mission from outside the robot (the simulated world's
    ground truth: contacts, clearance, pose error) and adds it to the report."""

    def mission_started(self) -> None: ...

    def sample(self) -> None: ...

    def true_position(self) -> tuple[float, float] | None:
        """Where the robot really is now (the trajectory's truth column)."""
        ...

    def mission_ended(self, result: MissionResult) -> None: ...


def new_mission_id(index: int) -> str:
    """The report's `mission_id`: its place in the run, and 48 random bits (the journal
    keeps missions of every run by this id)."""
    return f"{index + 1}-{uuid.uuid4().hex[:12]}"


class PathExecutor:
    def __init__(self, cfg: AlphaNConfig, floor_map: FloorMap, bus: Bus,
                 context: MissionContext, observer: MissionObserver | None = None,
                 journal: Journal | None = None):
        self.cfg = cfg
        self.map = floor_map
        self.bus = bus
        self.context = context
        self.observer = observer
        self.journal = journal
        self.period = cfg.runtime.control_period_s
        self.results: list[MissionResult] = []
        self.machine: MissionMachine | None = None  # the mission running now
        self.avoider = ObstacleAvoider(cfg, floor_map) if cfg.runtime.avoid_obstacles else None
        self.mission_ids = [new_mission_id(i) for i in range(len(cfg.missions))]

    async def run(self) -> list[MissionResult]:
        if self.journal is not None:
            now = asyncio.get_running_loop().time()
            for index, mission in enumerate(self.cfg.missions):
                self.journal.mission_queued(self.mission_ids[index], index, mission, "config",
                                            now)
        for index, mission in enumerate(self.cfg.missions):
            await self.run_mission(index, mission)
        return self.results

    async def run_mission(self, index: int, mission: MissionConfig) -> MissionResult:
        loop = asyncio.get_running_loop()
        mission_id = self.mission_ids[index]
        journal = self.journal
        self.context.mission_id = mission_id
        machine = self.machine = MissionMachine(self.cfg, self.map, mission, mission_id,
                                                self.avoider)
        self.results.append(machine.result)
        if journal is not None:
            journal.mission_started(mission_id, loop.time())
        if self.observer is not None:
            self.observer.mission_started()
        track = MissionTrack(loop.time())
        state = "failed"  # what the journal records at the end (the result's status else)
        try:
            while True:
                inputs = self._inputs(loop.time())
                step = machine.step(inputs)
                self._track(track, inputs, step)
                if journal is not None:
                    for event in step.events:
                        journal.event(mission_id, event.name, event.level, event.fields,
                                      inputs.now)
                if self._publish(step):
                    break
                await asyncio.sleep(self.period)
                if self.observer is not None:
                    self.observer.sample()
            state = machine.result.status
        except asyncio.CancelledError:
            machine.abort("interrupted: the daemon was stopped", loop.time(),
                          self._pose().travelled_m)
            state = "cancelled"
            raise
        finally:
            self._command(0.0, 0.0)
            track.finish(machine.result, loop.time(), self.bus.pose.value, self._truth())
            if self.observer is not None:
                self.observer.mission_ended(machine.result)
            if journal is not None:  # the result is final from here
                journal.mission_finished(mission_id, state, machine.result, loop.time())
            self.context.mission_id = None
        return machine.result

    def _inputs(self, now: float) -> MissionInputs:
        pose = self._pose()
        return MissionInputs(now, pose, self._velocity(), self.bus.obstacles.value,
                             tuple(self.bus.node_observations.drain()), pose.travelled_m)

    def _track(self, track: MissionTrack, inputs: MissionInputs, step: MissionStep) -> None:
        """What the report's trajectory, tag and relocation records need from this period."""
        pose = inputs.pose
        for obs in inputs.observations:
            track.observed(obs, pose)
        for event in step.events:
            track.event(event.name, event.fields, inputs.now, pose)
        if track.due(inputs.now, pose):
            track.add(inputs.now, pose, self._truth())

    def _truth(self) -> tuple[float, float] | None:
        return None if self.observer is None else self.observer.true_position()

    def _publish(self, step: MissionStep) -> bool:
        """Send out one step's results; True when the mission is over."""
        for event in step.events:
            getattr(log, event.level)(event.name, **event.fields)
        if step.pose_reset is not None:
            self.bus.pose_resets.publish_nowait(step.pose_reset)
        self._command(*step.wheel_rpm)
        return step.finished

    def _pose(self) -> Pose:
        pose = self.bus.pose.value
        assert pose is not None, "the localization task publishes a pose before we start"
        return pose

    def _velocity(self) -> tuple[float, float]:
        state = self.bus.wheel_states.value
        if state is None:
            return 0.0, 0.0
        robot = self.cfg.robot
        return twist_from_wheel_rpm(state.left_rpm, state.right_rpm, robot.wheel_diameter_m,
                                    robot.track_width_m)

    def _command(self, left_rpm: float, right_rpm: float) -> None:
        now = asyncio.get_running_loop().time()
        self.bus.wheel_commands.publish(WheelCommand(left_rpm, right_rpm, now))
