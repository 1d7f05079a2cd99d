"""The path executor: the asyncio glue around the mission state machine (mission/machine.py).

Every control period it gathers the machine's inputs from the bus (pose, measured wheel
speeds, the newest obstacle report, the tag reads since last time), steps the machine,
and publishes what comes out: the wheel command (every period, so the speed loop's
watchdog sees a live executor), the events as log lines, a pose reset for the localizer.

Missions come from one queue, run one after the other: the config's `[[missions]]` first,
then those submitted through the control API (api/server.py) as they arrive. Each one's
report is listed from its start, so a stopped daemon still reports it. With a journal
(runtime/journal.py) every mission is recorded as queued, started and finished, and every
event of the machine as a transition, as it happens (handed to the journal's thread:
nothing here waits on the disk). Without `stays_up` the executor returns when the queue is
empty (the config's missions are done); with it (the control API is on) it waits for more.
With `alpha-n run`'s journal the queue starts as the journal's open decided it
(runtime/resume.py: after a crash, the interrupted mission carried on and the never-started
ones re-queued), and every period of a mission is checkpointed (`checkpoint`).

The operator's controls, all in this glue (the machine is not told):

- pause: the running mission is no longer stepped; every period the wheels are commanded
  to 0 RPM (the robot stands where it is, the speed loop's watchdog stays fed) and the tag
  reads are kept for the machine, the first of each tag (standing still, nothing else is
  new). No queued mission starts. `resume` steps the machine on from where it was.
  The time paused counts on the mission's clock (its timeouts, a wait in progress).
- cancel: a queued mission leaves the queue. The running one is ended at its next period:
  the robot stops where it stands, the mission ends `cancelled`, and the queue is held
  (as by a pause) until `resume`: the robot is no longer where the next mission starts.
- stop (the soft stop): the running mission is cancelled that way; the caller stops the
  motors at once (the supervisor's emergency_stop).

In virtual time (simulation) the clock jumps only while a mission is driven: idle or
paused, the loop keeps real-time pace (runtime/virtual_time.py), waiting for commands.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import structlog

from alpha_n_daemon.config import AlphaNConfig, MissionConfig
from alpha_n_daemon.driving.avoidance import ObstacleAvoider
from alpha_n_daemon.messages import NodeObservation, Pose, WheelCommand
from alpha_n_daemon.mission.machine import MissionInputs, MissionMachine, MissionStep
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.mission_track import MissionTrack
from alpha_n_daemon.navigation.kinematics import twist_from_wheel_rpm
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.logging import MissionContext

if TYPE_CHECKING:
    from alpha_n_daemon.runtime.journal import Journal
    from alpha_n_daemon.runtime.resume import ResumePlan, StartQueue

__all__ = ["MissionObserver", "PathExecutor", "Pause", "QueueError", "QueuedMission"]

log = structlog.get_logger("executor")

#: the most missions waiting in the queue (a client in a loop must not fill the memory)
MAX_QUEUED = 100
#: recent faults kept for the status
MAX_FAULTS = 20
#: why an operator's cancel ended a mission (the report's `failure`)
CANCELLED_BY_OPERATOR = "cancelled by the operator"
SOFT_STOP = "soft stop by the operator"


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


class QueueError(Exception):
    """A queue operation that cannot be done; `kind` is "not_found" or "conflict"."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass
class QueuedMission:
    """One mission of this run's queue: the config's or a submitted one."""

    id: str
    position: int  # its place in the run, from 0 (the id starts with position + 1)
    mission: MissionConfig
    origin: str  # "config" | "submitted"
    queued_wall: float
    #: queued -> running -> completed | failed | cancelled (a queued one: cancelled only)
    state: str = "queued"
    started_wall: float | None = None
    finished_wall: float | None = None
    started_t: float | None = None  # the loop clock at its start
    start_distance_m: float = 0.0  # odometry at its start
    result: MissionResult | None = None
    #: set by cancel while it runs: the reason it is ended at its next period
    cancel_reason: str | None = None
    #: set when it is over (whatever the outcome)
    done: asyncio.Event = field(default_factory=asyncio.Event)
    #: it carries on a mission interrupted by a restart (runtime/resume.py)
    resume: ResumePlan | None = None

    @property
    def finished(self) -> bool:
        return self.state in ("completed", "failed", "cancelled")


@dataclass(frozen=True)
class Pause:
    """The queue is held: by "pause", "stop" or "cancel" (of the running mission)."""

    by: str
    reason: str
    since_wall: float


class PathExecutor:
    def __init__(self, cfg: AlphaNConfig, floor_map: FloorMap, bus: Bus,
                 context: MissionContext, observer: MissionObserver | None = None,
                 journal: Journal | None = None, stays_up: bool = False,
                 on_finished: Callable[[QueuedMission], None] | None = None,
                 checkpoint: Callable[[str, str, Pose, float], None] | None = None):
        self.cfg = cfg
        self.map = floor_map
        self.bus = bus
        self.context = context
        self.observer = observer
        self.journal = journal
        #: wait for submitted missions when the queue is empty (the control API is on)
        self.stays_up = stays_up
        #: called after each mission ends (the supervisor writes the report)
        self.on_finished = on_finished
        #: called every control period of a mission with (its id, the machine's phase, the
        #: pose, the loop clock): the pose checkpoint a restart starts from (resume.py)
        self.checkpoint = checkpoint
        self.period = cfg.runtime.control_period_s
        self.results: list[MissionResult] = []
        self.machine: MissionMachine | None = None  # the mission running now
        self.avoider = ObstacleAvoider(cfg, floor_map) if cfg.runtime.avoid_obstacles else None
        #: every mission of this run, in the order queued
        self.missions: list[QueuedMission] = []
        self.queue: deque[QueuedMission] = deque()
        self.current: QueuedMission | None = None
        self.paused: Pause | None = None
        #: the newest warnings and errors: the machine's events and the bus's faults
        self.faults: deque[dict[str, Any]] = deque(maxlen=MAX_FAULTS)
        #: the node whose tag was verified last (a read, or a relocation's find)
        self.last_node: str | None = None
        self._paced = False

    # ------------------------------------------------------------------ the queue

    def submit(self, mission: MissionConfig, origin: str = "submitted") -> QueuedMission:
        """Append a (validated) mission to the queue; it starts when the ones before it
        are done (and the queue is not held)."""
        if len(self.queue) >= MAX_QUEUED:
            raise QueueError("conflict", f"the queue is full ({MAX_QUEUED} missions waiting)")
        position = len(self.missions)
        entry = QueuedMission(new_mission_id(position), position, mission, origin, time.time())
        self.missions.append(entry)
        self.queue.append(entry)
        if self.journal is not None:
            self.journal.mission_queued(entry.id, position, mission, origin,
                                        asyncio.get_running_loop().time())
        if origin != "config":
            log.info("mission_queued", mission=entry.id, source=mission.source,
                     destination=mission.destination, origin=origin, ahead=len(self.queue) - 1)
        return entry

    def find(self, ref: str) -> QueuedMission:
        """A mission of this run by its id, or by its number in the run (the id's first
        part: "3" for "3-0a1b2c3d4e5f")."""
        for entry in self.missions:
            if entry.id == ref:
                return entry
        if ref.isdigit():
            index = int(ref) - 1
            if 0 <= index < len(self.missions):
                return self.missions[index]
        raise QueueError("not_found", f"no mission {ref!r} in this run")

    def cancel(self, ref: str, reason: str = CANCELLED_BY_OPERATOR) -> QueuedMission:
        """Cancel a queued mission (it leaves the queue) or the running one (ended at its
        next period, the queue held). A finished one is a conflict."""
        entry = self.find(ref)
        if entry.finished:
            raise QueueError("conflict", f"mission {entry.id} is already {entry.state}")
        if entry.state == "queued":
            self.queue.remove(entry)
            now = asyncio.get_running_loop().time()
            entry.result = MissionResult(entry.id, entry.mission.source,
                                         entry.mission.destination, status="cancelled",
                                         failure=reason)
            entry.state, entry.finished_wall = "cancelled", time.time()
            if self.journal is not None:
                self.journal.mission_finished(entry.id, "cancelled", entry.result, now)
            entry.done.set()
            log.info("mission_cancelled", mission=entry.id, was="queued", reason=reason)
            return entry
        if entry.cancel_reason is None:
            entry.cancel_reason = reason
            self._command(0.0, 0.0)  # now, not at the next period
            self._hold("cancel", f"mission {entry.id} was cancelled where it stood")
            log.warning("mission_cancelling", mission=entry.id, reason=reason)
        return entry

    def pause(self) -> bool:
        """Hold the queue and the running mission; False if it was held already."""
        if self.paused is not None:
            return False
        self._hold("pause", "paused by the operator")
        if self.current is not None:
            self._command(0.0, 0.0)
        return True

    def stop(self) -> QueuedMission | None:
        """The soft stop: cancel the running mission (if any) and hold the queue. The caller
        stops the motors. Returns the mission stopped."""
        if self.paused is not None and self.paused.by != "stop":
            self.paused = None  # held by a pause or a cancel: a stop now, as asked
        self._hold("stop", SOFT_STOP)
        entry = self.current
        if entry is not None and not entry.finished:
            self.cancel(entry.id, SOFT_STOP)  # (the queue is held already: by "stop")
        return entry

    def resume(self) -> bool:
        """Let the queue (and a paused mission) go on; False if nothing was held."""
        held, self.paused = self.paused, None
        if held is None:
            return False
        log.info("queue_resumed", held_by=held.by,
                 held_s=round(time.time() - held.since_wall, 3))
        if self.current is not None and self.journal is not None and \
                self.current.cancel_reason is None:
            self.journal.event(self.current.id, "resumed", "info", {"held_by": held.by},
                               asyncio.get_running_loop().time())
        return True

    def _hold(self, by: str, reason: str) -> None:
        if self.paused is not None:
            return  # held already: the first reason stands
        self.paused = Pause(by, reason, time.time())
        log.warning("queue_held", by=by, reason=reason,
                    mission=None if self.current is None else self.current.id)
        if by == "pause" and self.current is not None and self.journal is not None:
            self.journal.event(self.current.id, "paused", "warning", {"reason": reason},
                               asyncio.get_running_loop().time())

    def _next(self) -> QueuedMission | None:
        if self.paused is not None or not self.queue:
            return None
        return self.queue.popleft()

    # ------------------------------------------------------------------ running

    async def run(self) -> list[MissionResult]:
        start = self.journal.start if self.journal is not None else None
        if start is None:
            for mission in self.cfg.missions:
                self.submit(mission, "config")
        else:
            self._seed(start)
        while True:
            entry = self._next()
            if entry is None:
                if not self.stays_up:
                    return self.results
                await self._idle()
                continue
            await self.run_mission(entry)
            if self.on_finished is not None:
                self.on_finished(entry)

    def _seed(self, start: StartQueue) -> None:
        """The queue the journal's open decided (runtime/resume.py: after a restart, the
        interrupted mission carried on and the never-started ones re-queued; else the
        config's): journaled already."""
        for item in start.entries:
            assert item.position == len(self.missions)
            entry = QueuedMission(item.id, item.position, item.mission, item.origin,
                                  item.queued_wall, resume=item.resume)
            self.missions.append(entry)
            self.queue.append(entry)
        if start.hold is not None:
            self._hold("restart", start.hold)

    async def _idle(self) -> None:
        """Nothing to run (the queue is empty or held): wait for a mission, at real-time
        pace in simulation, reading what the bus brings so nothing piles up."""
        self._pace(True)
        log.info("queue_waiting", held_by=None if self.paused is None else self.paused.by,
                 queued=len(self.queue))
        while not self._next_ready():
            self.bus.node_observations.drain()  # standing still: nothing to verify
            self._collect_faults()
            await asyncio.sleep(self.period)

    def _next_ready(self) -> bool:
        return self.paused is None and bool(self.queue)

    async def run_mission(self, entry: QueuedMission) -> MissionResult:
        loop = asyncio.get_running_loop()
        mission_id = entry.id
        journal = self.journal
        self._pace(False)  # in simulation the clock jumps while a mission is driven
        self.context.mission_id = mission_id
        machine = self.machine = MissionMachine(self.cfg, self.map, entry.mission,
                                                mission_id, self.avoider, entry.resume)
        self.current, entry.result, entry.state = entry, machine.result, "running"
        entry.started_wall, entry.started_t = time.time(), loop.time()
        entry.start_distance_m = self._pose().travelled_m
        self.results.append(machine.result)
        if journal is not None:
            journal.mission_started(mission_id, loop.time())
        if self.observer is not None:
            self.observer.mission_started()
        track = MissionTrack(loop.time())
        state = "failed"  # what the journal records at the end (the result's status else)
        held: list[NodeObservation] = []  # tag reads while paused, for the machine
        try:
            while True:
                if entry.cancel_reason is not None:
                    machine.abort(entry.cancel_reason, loop.time(), self._pose().travelled_m)
                    machine.result.status = "cancelled"
                    log.warning("mission_cancelled", was="running", reason=entry.cancel_reason,
                                phase=machine.phase)
                    break
                if self.paused is not None:
                    self._paused_period(held)
                    await asyncio.sleep(self.period)
                    continue
                self._pace(False)
                inputs = self._inputs(loop.time(), held)
                held = []
                step = machine.step(inputs)
                self._track(track, inputs, step)
                if journal is not None:
                    for event in step.events:
                        journal.event(mission_id, event.name, event.level, event.fields,
                                      inputs.now)
                if self.checkpoint is not None:
                    self.checkpoint(mission_id, machine.phase, inputs.pose, inputs.now)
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
            entry.state, entry.finished_wall = state, time.time()
            self.current = None
            entry.done.set()
        return machine.result

    def _paused_period(self, held: list[NodeObservation]) -> None:
        """One period of a paused mission: wheels at zero, the tag reads kept (the first
        of each tag: standing still, a tag read again says nothing new)."""
        self._pace(True)
        self._command(0.0, 0.0)
        seen = {obs.tag.node_id for obs in held}
        for obs in self.bus.node_observations.drain():
            if obs.tag.node_id not in seen:
                seen.add(obs.tag.node_id)
                held.append(obs)
        self._collect_faults()

    def _pace(self, real_time: bool) -> None:
        """Virtual time: jump while driving, real-time pace while waiting for a command."""
        if real_time == self._paced:
            return
        pace = getattr(asyncio.get_running_loop(), "pace_real_time", None)
        if pace is not None:
            pace(real_time)
        self._paced = real_time

    def _inputs(self, now: float, held: list[NodeObservation] | None = None) -> MissionInputs:
        pose = self._pose()
        self._collect_faults()
        observations = self.bus.node_observations.drain()
        if held:
            observations = held + observations
        return MissionInputs(now, pose, self._velocity(), self.bus.obstacles.value,
                             tuple(observations), pose.travelled_m)

    def _collect_faults(self) -> None:
        for fault in self.bus.faults.drain():
            self.faults.append({"wall": time.time(), "source": fault.source, "level": "error",
                                "event": "fault", "message": fault.message, "mission": None})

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
            self._note(event.name, event.level, event.fields)
        if step.pose_reset is not None:
            self.bus.pose_resets.publish_nowait(step.pose_reset)
        self._command(*step.wheel_rpm)
        return step.finished

    def _note(self, name: str, level: str, fields: dict[str, Any]) -> None:
        """What the status shows of an event: the last node verified, recent faults."""
        if name in ("node_verified", "relocated"):
            self.last_node = fields.get("node", self.last_node)
        if level in ("warning", "error"):
            self.faults.append({"wall": time.time(), "source": "mission", "level": level,
                                "event": name, "fields": dict(fields),
                                "mission": self.context.mission_id})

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
