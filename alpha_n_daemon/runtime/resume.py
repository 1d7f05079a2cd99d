"""Resume after a restart (`[runtime] on_restart`; docs/resume.md).

A start of `alpha-n run` whose journal shows that the last run did not end (SIGKILL, a crash,
a power cut) carries on with that run's queue instead of queuing the config's missions
again: the mission it left running (marked `interrupted`) is handled by the policy, and the
missions it had queued but never started are queued again, once, behind it. All of that is
decided and written in the one transaction that opens the journal (runtime/journal.py,
`Journal.open(restart=...)`): a start killed half-way leaves either the old state or the new
one, so a mission is never lost and never carried over twice.

This module holds the parts that are not SQL:

- `progress_of`: the journal's view of what a mission had done when its daemon died (the
  phase, whether the item was delivered, the tag verified last and the pose with it, the
  corridor it was on, how much of the wait was done), folded from its transitions;
- `plan_resume`: what a policy leaves to do (`ResumePlan`, handed to the mission machine);
- the pose checkpoint: the robot's own estimate, rewritten every control period into a small
  file in the state directory (two slots with a checksum, `SlotFile`: a kill or a torn
  write leaves the previous record), so the resumed mission starts its relocation scan
  from where the robot believed it stood; without one (or when the journal's last
  verification is newer) the journal's last verified node and corridor are the prior;
- in simulation the simulated world's true pose, saved the same way, so the restarted
  simulated robot stands where the killed one physically stood (`restore_world`).
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
import uuid
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import structlog

if TYPE_CHECKING:
    from alpha_n_daemon.config import AlphaNConfig, MissionConfig
    from alpha_n_daemon.messages import Pose
    from alpha_n_daemon.planning import FloorMap
    from alpha_n_daemon.runtime.journal import Journal

log = structlog.get_logger("resume")

POLICIES = ("resume", "return_to_source", "abandon")
#: the robot's estimate, every control period of a mission (state directory)
CHECKPOINT_FILE = "pose.checkpoint"
#: in simulation: the simulated world's true pose (state directory)
SIM_WORLD_FILE = "sim_world.checkpoint"
#: a checkpoint is rewritten at least this often while a mission runs (loop seconds), and
#: whenever the estimate moved by CHECKPOINT_MOVE_M or turned by CHECKPOINT_TURN_RAD
CHECKPOINT_EVERY_S = 1.0
CHECKPOINT_MOVE_M = 0.005
CHECKPOINT_TURN_RAD = math.radians(0.5)
#: the learned calibration is journaled too (a `calibration` transition), this often while
#: a mission runs (loop seconds): what a restart has of it when a power cut lost the
#: checkpoint's last page
CALIBRATION_JOURNAL_EVERY_S = 30.0
#: the start uncertainty of a resumed estimate is never below this (the robot coasts after
#: the power goes; a checkpoint is up to a period old)
MIN_SIGMA_M = 0.05
MIN_SIGMA_HEADING_DEG = 2.0
#: without a checkpoint: the journal's last verification, its heading this uncertain
JOURNAL_SIGMA_HEADING_DEG = 5.0
#: the largest start uncertainty the pose filter takes (`initial_position_sigma_m` <= 2)
MAX_SIGMA_M = 2.0
MAX_SIGMA_HEADING_DEG = 45.0
#: a checkpoint taken while the robot moved: the estimate already lagged the wheels (the
#: sensors' latency) and the robot coasts on when the power goes (about one motor time
#: constant). A restart's start uncertainty covers this long of the motion the checkpoint
#: recorded: 8.6 deg for a kill in a turn at 1.5 rad/s, where the old 2 deg floor let a
#: mid-turn restart leave 3 deg off believed to 2 (a lost robot, crash test)
MOTION_AFTER_CHECKPOINT_S = 0.1
_FINAL = ("completed", "failed", "cancelled")


def new_mission_id(position: int) -> str:
    """A mission id as the executor makes them: its place in the run, 48 random bits."""
    return f"{position + 1}-{uuid.uuid4().hex[:12]}"


# ---------------------------------------------------------------------- what was in progress


class StepLike(Protocol):
    """A journal transition (journal_report.TransitionRow has these)."""

    @property
    def kind(self) -> str: ...

    @property
    def name(self) -> str: ...

    @property
    def loop_t(self) -> float | None: ...

    @property
    def wall_t(self) -> float: ...

    @property
    def fields(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Step:
    kind: str
    name: str
    loop_t: float | None
    wall_t: float
    fields: dict[str, Any]


@dataclass(frozen=True)
class Progress:
    """What a mission had done when its daemon died, as its transitions tell it."""

    #: "starting" (verifying its source), "going" (to the destination), "waiting" (at the
    #: destination, delivered), "returning" (to its source)
    phase: str = "starting"
    delivered: bool = False
    #: the tag verified last: a node's (node_verified), or what a relocation scan found
    #: (a node's or a corridor tag's)
    last_node: str | None = None
    #: the estimate (x, y metres, heading radians) and its sigma at that verification
    last_pose: tuple[float, float, float] | None = None
    last_sigma_m: float | None = None
    verified_wall: float | None = None
    #: the way it was driving when it died: (from node or corridor tag, to node)
    leg: tuple[str, str] | None = None
    #: of the wait at the destination, this much was done (seconds on the dead run's clock)
    waited_s: float = 0.0
    #: a carried-over mission: the policy it carries out ("resume" | "return_to_source")
    mode: str | None = None
    #: how many restarts it was carried over
    restarts: int = 0
    #: it reached its end (a final state, or mission_completed) before the daemon died
    finished: bool = False
    #: the pose filter's learned calibration, as last journaled (calibration_of)
    calibration: dict[str, Any] | None = None

    def fields(self) -> dict[str, Any]:
        """JSON for the journal (clock-free: nothing here needs the dead run's clock)."""
        out = asdict(self)
        out["last_pose"] = None if self.last_pose is None else [round(v, 4)
                                                                 for v in self.last_pose]
        out["leg"] = None if self.leg is None else list(self.leg)
        out["waited_s"] = round(self.waited_s, 3)
        return out

    @classmethod
    def from_fields(cls, f: dict[str, Any]) -> Progress:
        pose = f.get("last_pose")
        leg = f.get("leg")
        return cls(phase=str(f.get("phase", "starting")), delivered=bool(f.get("delivered")),
                   last_node=f.get("last_node"),
                   last_pose=None if not pose else (float(pose[0]), float(pose[1]),
                                                    float(pose[2])),
                   last_sigma_m=f.get("last_sigma_m"), verified_wall=f.get("verified_wall"),
                   leg=None if not leg else (str(leg[0]), str(leg[1])),
                   waited_s=float(f.get("waited_s", 0.0)), mode=f.get("mode"),
                   restarts=int(f.get("restarts", 0)), finished=bool(f.get("finished")),
                   calibration=f.get("calibration") if isinstance(f.get("calibration"), dict)
                   else None)


def _event_pose(f: dict[str, Any]) -> tuple[tuple[float, float, float] | None, float | None]:
    pose = f.get("pose")
    if not isinstance(pose, dict):
        return None, None
    try:
        return ((float(pose["x"]), float(pose["y"]), math.radians(float(pose["heading_deg"]))),
                None if pose.get("sigma_m") is None else float(pose["sigma_m"]))
    except (KeyError, TypeError, ValueError):
        return None, None


def progress_of(steps: Sequence[StepLike], crash_t: float | None = None) -> Progress:
    """The mission's progress from its transitions, in order (a carried-over mission's
    first one, `queued`, carries what it inherited). `crash_t`: the loop clock when the
    daemon died, where a checkpoint of this very mission tells it (else its last
    transition's): how much of a wait in progress was done."""
    p: dict[str, Any] = asdict(Progress())
    wait_started: float | None = None  # this row's loop clock: the (remaining) wait began
    waited_before = 0.0
    last_t: float | None = None
    for s in steps:
        if s.loop_t is not None:
            last_t = s.loop_t
        f = s.fields
        if s.kind == "state":
            if s.name == "queued" and isinstance(f.get("progress"), dict):
                p = asdict(Progress.from_fields(f["progress"]))
                p["mode"] = f.get("mode", p["mode"])
                p["restarts"] = int(p["restarts"]) + 1
                waited_before = float(p["waited_s"])
            elif s.name in _FINAL:
                p["finished"] = True
            continue
        name = s.name
        if name == "route_planned":
            if p["phase"] == "starting":
                back = p["delivered"] or p["mode"] == "return_to_source"
                p["phase"] = "returning" if back else "going"
        elif name in ("node_verified", "relocated"):
            p["last_node"] = f.get("node", p["last_node"])
            p["last_pose"], p["last_sigma_m"] = _event_pose(f)
            p["verified_wall"] = s.wall_t
            p["leg"] = None
        elif name == "rejoining_route":
            p["leg"] = (f.get("tag"), f.get("node"))
        elif name == "leg_started":
            p["leg"] = (f.get("from"), f.get("to"))
        elif name == "delivered":
            p["delivered"], p["phase"] = True, "waiting"
            wait_started, waited_before = s.loop_t, 0.0
        elif name == "waiting":
            p["phase"] = "waiting"
            wait_started, waited_before = s.loop_t, float(f.get("waited_s", 0.0))
        elif name == "returning":
            p["phase"] = "returning"
            wait_started = None
        elif name == "mission_completed":
            p["finished"] = True
        elif name == "calibration":
            p["calibration"] = dict(f)
    if p["phase"] == "waiting":
        end = crash_t if crash_t is not None else last_t
        extra = 0.0 if wait_started is None or end is None else max(0.0, end - wait_started)
        p["waited_s"] = waited_before + extra
    leg = p["leg"]
    p["leg"] = None if not leg or None in leg else (str(leg[0]), str(leg[1]))
    return Progress(**p)


# ---------------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class Checkpoint:
    """The robot's estimate at its last checkpoint."""

    run: int
    mission: str | None
    phase: str
    t: float  # the loop clock of that run
    wall: float
    x: float
    y: float
    theta: float
    sigma_m: float
    sigma_heading_rad: float
    #: what the pose filter had learned of the odometry's systematic errors (see
    #: calibration_of); None: not recorded
    calibration: dict[str, Any] | None = None
    #: the motion when it was written (from the estimates just before), and how old the
    #: estimate was then (its time to the loop's): 0 in checkpoints without them
    yaw_rate_rps: float = 0.0
    speed_mps: float = 0.0
    age_s: float = 0.0

    def start(self) -> tuple[tuple[float, float, float], float, float]:
        """The pose a restart starts from, its sigma (m) and heading sigma (degrees):
        the estimate carried on to the moment it was written at the motion it recorded,
        its uncertainty grown by MOTION_AFTER_CHECKPOINT_S of that motion, within the
        MIN_/MAX_ bounds."""
        turned = self.yaw_rate_rps * self.age_s
        mid, run = self.theta + 0.5 * turned, self.speed_mps * self.age_s
        pose = (self.x + run * math.cos(mid), self.y + run * math.sin(mid),
                math.remainder(self.theta + turned, math.tau))
        sigma = math.hypot(self.sigma_m, self.speed_mps * MOTION_AFTER_CHECKPOINT_S)
        heading = math.hypot(self.sigma_heading_rad,
                             self.yaw_rate_rps * MOTION_AFTER_CHECKPOINT_S)
        return (pose, min(MAX_SIGMA_M, max(MIN_SIGMA_M, sigma)),
                min(MAX_SIGMA_HEADING_DEG, max(MIN_SIGMA_HEADING_DEG, math.degrees(heading))))

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Checkpoint | None:
        try:
            values = (int(doc["run"]), doc.get("mission"), str(doc.get("phase", "")),
                      float(doc["t"]), float(doc["wall"]), float(doc["x"]), float(doc["y"]),
                      float(doc["theta"]), float(doc["sigma_m"]),
                      float(doc["sigma_heading_rad"]))
        except (KeyError, TypeError, ValueError):
            return None
        if not all(math.isfinite(v) for v in values[3:]):
            return None
        calibration = doc.get("calibration")
        motion = []
        for key in ("yaw_rate_rps", "speed_mps", "age_s"):
            value = doc.get(key, 0.0)
            ok = isinstance(value, int | float) and not isinstance(value, bool) \
                and math.isfinite(value)
            motion.append(float(value) if ok else 0.0)
        return cls(*values, calibration if isinstance(calibration, dict) else None, *motion)


class SlotFile:
    """A small record rewritten in place, never torn: two fixed-size slots written in turn
    (`pwrite`, no rename, no fsync: microseconds on the loop), each with a sequence number
    and a CRC-32. The reader takes the valid slot with the higher number, so a write cut
    short (a power cut mid-write) leaves the one before. A SIGKILL loses nothing written
    (the page cache survives the process); a power cut may lose the last seconds, and the
    journal (synchronous) is then the newer record."""

    SLOT = 1024
    _HEAD = struct.Struct("<4sQII")  # magic, sequence, payload length, crc32
    MAGIC = b"ANck"

    def __init__(self, path: Path):
        self.path = path
        self.fd: int | None = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
        self.seq = max((seq for seq, _ in self._slots(self.fd)), default=0)

    @classmethod
    def _slots(cls, fd: int) -> list[tuple[int, dict[str, Any]]]:
        out = []
        for slot in (0, 1):
            raw = os.pread(fd, cls.SLOT, slot * cls.SLOT)
            if len(raw) < cls._HEAD.size:
                continue
            magic, seq, length, crc = cls._HEAD.unpack_from(raw)
            body = raw[cls._HEAD.size:cls._HEAD.size + length]
            if magic != cls.MAGIC or len(body) != length or zlib.crc32(body) != crc:
                continue
            try:
                doc = json.loads(body)
            except ValueError:
                continue
            if isinstance(doc, dict):
                out.append((seq, doc))
        return out

    @classmethod
    def read(cls, path: Path) -> dict[str, Any] | None:
        """The newest intact record (None: no file, or none intact)."""
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return None
        try:
            slots = cls._slots(fd)
        finally:
            os.close(fd)
        return max(slots, key=lambda s: s[0])[1] if slots else None

    def write(self, doc: dict[str, Any]) -> None:
        if self.fd is None:
            return
        body = json.dumps(doc, separators=(",", ":")).encode()
        if self._HEAD.size + len(body) > self.SLOT:
            raise ValueError(f"checkpoint record too long ({len(body)} bytes)")
        self.seq += 1
        record = self._HEAD.pack(self.MAGIC, self.seq, len(body), zlib.crc32(body)) + body
        os.pwrite(self.fd, record.ljust(self.SLOT, b"\0"), (self.seq % 2) * self.SLOT)

    def close(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)


def read_checkpoint(state_dir: Path) -> Checkpoint | None:
    doc = SlotFile.read(state_dir / CHECKPOINT_FILE)
    return None if doc is None else Checkpoint.from_doc(doc)


def forget_saved_state(state_dir: Path) -> None:
    """A fresh start (the last run ended): the last chain's checkpoints say nothing about
    this run; removed before this run writes its own."""
    for name in (CHECKPOINT_FILE, SIM_WORLD_FILE):
        try:
            (state_dir / name).unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("checkpoint_not_removed", file=str(state_dir / name),
                        error=exc.strerror or str(exc))


class Checkpointer:
    """The executor's per-period hook while a mission runs: the estimate into
    CHECKPOINT_FILE and, in simulation, the world's true pose into SIM_WORLD_FILE, each
    time the estimate moved or turned a little, and at least once a second (a wait's
    progress). A write that fails is logged once and the checkpoints stop."""

    def __init__(self, state_dir: Path, run_id: int, world: Any = None,
                 localizer: Any = None, journal: Any = None):
        self.run_id = run_id
        self.world = world
        self.localizer = localizer
        self.journal = journal
        self._journaled: tuple[str, float] | None = None  # (mission, loop clock)
        self._pose_file: SlotFile | None = None
        self._world_file: SlotFile | None = None
        self._last: tuple[float, float, float, float, str, str] | None = None
        #: the last two distinct estimates seen (their difference: the motion)
        self._seen: tuple[Pose | None, Pose | None] = (None, None)
        try:
            self._pose_file = SlotFile(state_dir / CHECKPOINT_FILE)
            if world is not None:
                self._world_file = SlotFile(state_dir / SIM_WORLD_FILE)
        except OSError as exc:
            self._failed(exc)

    def __call__(self, mission_id: str, phase: str, pose: Pose, now: float) -> None:
        if self.journal is not None and self.localizer is not None and (
                self._journaled is None or self._journaled[0] != mission_id
                or now - self._journaled[1] >= CALIBRATION_JOURNAL_EVERY_S):
            self._journaled = (mission_id, now)
            self.journal.event(mission_id, "calibration", "debug",
                               calibration_of(self.localizer), now)
        if self._pose_file is None:
            return
        if self._seen[1] is None or pose.t > self._seen[1].t:
            self._seen = (self._seen[1], pose)
        previous = self._seen[0]
        last = self._last
        if (last is not None and last[4] == mission_id and last[5] == phase
                and now - last[3] < CHECKPOINT_EVERY_S
                and math.hypot(pose.x - last[0], pose.y - last[1]) < CHECKPOINT_MOVE_M
                and abs(math.remainder(pose.theta - last[2], math.tau)) < CHECKPOINT_TURN_RAD):
            return
        self._last = (pose.x, pose.y, pose.theta, now, mission_id, phase)
        wall = time.time()
        yaw_rate = speed = 0.0
        if previous is not None and 0.0 < pose.t - previous.t <= CHECKPOINT_EVERY_S:
            dt = pose.t - previous.t
            yaw_rate = math.remainder(pose.theta - previous.theta, math.tau) / dt
            speed = math.copysign(math.hypot(pose.x - previous.x, pose.y - previous.y) / dt,
                                  math.cos(pose.theta) * (pose.x - previous.x)
                                  + math.sin(pose.theta) * (pose.y - previous.y))
        sigma = pose.sigma_max()
        if pose.rival is not None:  # two hypotheses compete: it may be at either
            sigma = max(sigma, math.hypot(pose.rival[0] - pose.x, pose.rival[1] - pose.y))
        try:
            self._pose_file.write({
                "run": self.run_id, "mission": mission_id, "phase": phase, "t": now,
                "wall": wall, "x": pose.x, "y": pose.y, "theta": pose.theta,
                "sigma_m": sigma, "sigma_heading_rad": pose.sigma_theta,
                "yaw_rate_rps": yaw_rate, "speed_mps": speed, "age_s": max(0.0, now - pose.t),
                "calibration": None if self.localizer is None
                else calibration_of(self.localizer)})
            if self._world_file is not None:
                world = self.world  # as of its last sync: syncing here would change the run
                v, omega = world.ground_velocity()
                self._world_file.write({"run": self.run_id, "t": world.t, "wall": wall,
                                        "x": world.x, "y": world.y, "theta": world.theta,
                                        "v_mps": v, "omega_rps": omega})
        except (OSError, ValueError) as exc:
            self._failed(exc)

    def _failed(self, exc: Exception) -> None:
        log.error("checkpoint_write_failed", error=f"{type(exc).__name__}: {exc}",
                  detail="no pose checkpoints from now: a restart relies on the journal")
        self.close()

    def close(self) -> None:
        for slot in (self._pose_file, self._world_file):
            if slot is not None:
                slot.close()
        self._pose_file = self._world_file = None


#: the pose filter's states carried over a restart: the odometry's systematic errors
#: (wheel scale, diameter ratio, track) and the gyro's scale error, which it learns from the
#: tags mission after mission; not the gyro's bias, which a start measures standing still
#: (and which a power cycle changes)
CALIBRATION_TERMS = ("ES", "ED", "EB", "KG")


def calibration_of(localizer: Any) -> dict[str, Any]:
    """The learned calibration (CALIBRATION_TERMS: estimate and covariance block) of the
    localizer's likeliest pose hypothesis (localization/pose_filter.py's state vector)."""
    from alpha_n_daemon.localization import pose_filter

    f = localizer.filter.best
    index = [getattr(pose_filter, name) for name in CALIBRATION_TERMS]
    return {"terms": list(CALIBRATION_TERMS),
            "x": [float(f"{float(f.x[i]):.6g}") for i in index],
            "P": [[float(f"{float(f.P[i, j]):.6g}") for j in index] for i in index]}


def restore_calibration(localizer: Any, saved: dict[str, Any]) -> list[str]:
    """Seed a new localizer with the calibration a checkpoint carries (each term its new
    filter estimates at all: a prior variance above zero), estimate and covariance block
    as saved, uncorrelated with the pose. Returns the terms restored."""
    from alpha_n_daemon.localization import pose_filter

    try:
        terms = [str(t) for t in saved["terms"]]
        x = [float(v) for v in saved["x"]]
        cov = [[float(v) for v in row] for row in saved["P"]]
    except (KeyError, TypeError, ValueError):
        return []
    if len(x) != len(terms) or len(cov) != len(terms) or any(len(r) != len(terms)
                                                             for r in cov):
        return []
    if not all(math.isfinite(v) for v in x) or not all(math.isfinite(v) for r in cov
                                                       for v in r):
        return []
    restored: list[str] = []
    for h in localizer.filter.hypotheses:
        f = h.filter
        keep = [k for k, name in enumerate(terms)
                if isinstance(getattr(pose_filter, name, None), int)
                and f.P[getattr(pose_filter, name), getattr(pose_filter, name)] > 0
                and cov[k][k] > 0]
        index = [getattr(pose_filter, terms[k]) for k in keep]
        for a, ka in zip(index, keep, strict=True):
            f.x[a] = x[ka]
            f.P[a, :] = 0.0
            f.P[:, a] = 0.0
        for a, ka in zip(index, keep, strict=True):
            for b, kb in zip(index, keep, strict=True):
                f.P[a, b] = cov[ka][kb]
        restored = [terms[k] for k in keep]
    return restored


def restore_world(world: Any, state_dir: Path) -> tuple[float, float, float] | None:
    """In simulation, after a crash: the simulated robot stands where the killed daemon's
    world last had it, rolled on by the coast of the motion it had then (x, y, heading;
    the rest of the world starts afresh: its clock, the obstacles' schedule, the random
    streams). Returns the pose restored (None: no saved world)."""
    doc = SlotFile.read(state_dir / SIM_WORLD_FILE)
    if doc is None:
        return None
    try:
        x, y, theta = float(doc["x"]), float(doc["y"]), float(doc["theta"])
        v, omega = float(doc.get("v_mps", 0.0)), float(doc.get("omega_rps", 0.0))
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(value) for value in (x, y, theta, v, omega)):
        return None
    world.x, world.y, world.theta = x, y, theta
    world.coast(v, omega)
    return world.x, world.y, world.theta


# ---------------------------------------------------------------------- the plans


@dataclass(frozen=True)
class ResumePlan:
    """What is left of an interrupted mission, for the mission machine."""

    resumes: str  # the interrupted mission's id
    mode: str  # "resume" | "return_to_source"
    progress: Progress
    #: the wait still owed at the destination (mode resume, the item delivered)
    wait_left_s: float
    #: the estimate it starts from: (x, y, heading) and its sigma, and where it came from
    #: ("checkpoint": the robot's last one; "journal": the last verification; None: only
    #: the last node, or the source, is known)
    pose: tuple[float, float, float] | None = None
    sigma_m: float | None = None
    sigma_heading_deg: float | None = None
    pose_from: str | None = None

    def fields(self) -> dict[str, Any]:
        return {"resumes": self.resumes, "mode": self.mode,
                "progress": self.progress.fields(), "wait_left_s": round(self.wait_left_s, 3),
                "pose": None if self.pose is None else [round(v, 4) for v in self.pose],
                "sigma_m": self.sigma_m, "sigma_heading_deg": self.sigma_heading_deg,
                "pose_from": self.pose_from}


def plan_resume(mission_id: str, progress: Progress, policy: str, wait_s: float,
                checkpoint: Checkpoint | None) -> ResumePlan:
    """The plan of a `resume` or `return_to_source` restart. A mission already carried
    over keeps the mode it had (one on its way back stays on its way back)."""
    mode = progress.mode or policy
    wait_left = max(0.0, wait_s - progress.waited_s) if progress.phase == "waiting" else 0.0
    pose = sigma = sigma_heading = pose_from = None
    use_checkpoint = checkpoint is not None and (
        progress.verified_wall is None or checkpoint.wall >= progress.verified_wall)
    if use_checkpoint:
        assert checkpoint is not None
        pose, sigma, sigma_heading = checkpoint.start()
        pose_from = "checkpoint"
    elif progress.last_pose is not None:
        pose, pose_from = progress.last_pose, "journal"
    return ResumePlan(mission_id, mode, progress, wait_left, pose, sigma, sigma_heading,
                      pose_from)


@dataclass(frozen=True)
class StartEntry:
    """A mission this run starts with, already in the journal (queued at its open)."""

    id: str
    position: int
    mission: MissionConfig
    origin: str
    queued_wall: float
    resume: ResumePlan | None = None
    requeued_from: str | None = None


@dataclass
class StartQueue:
    """What `Journal.open(restart=...)` decided this run starts with."""

    entries: list[StartEntry] = field(default_factory=list)
    #: the run this one carries on (it did not end: killed, crashed, power lost); None: a
    #: fresh start (the config's missions were queued)
    continues_run: int | None = None
    #: the queue is held from the start (on_restart = "abandon"): why
    hold: str | None = None
    #: what happened to each interrupted mission: (its id, the outcome in words)
    outcomes: list[tuple[str, str]] = field(default_factory=list)
    #: the checkpoint the plans used
    checkpoint: Checkpoint | None = None


@dataclass(frozen=True)
class RestartRules:
    """What `Journal.open` needs to decide a start's queue."""

    policy: str  # [runtime] on_restart
    missions: Sequence[MissionConfig]  # the config's, queued on a fresh start
    #: validates a carried-over mission on this config's map (config.check_mission); raises
    check: Callable[[dict[str, Any]], MissionConfig]
    checkpoint: Checkpoint | None = None


# ---------------------------------------------------------------------- the start estimate


@dataclass(frozen=True)
class Estimate:
    """The localizer's start after a crash: where the robot is believed to be."""

    x: float
    y: float
    theta: float
    sigma_m: float
    sigma_heading_deg: float
    source: str  # "checkpoint" | "journal" | "map"
    #: the pose filter's calibration the last checkpoint carried (restore_calibration)
    calibration: dict[str, Any] | None = None


def _leg_geometry(floor_map: FloorMap, leg: tuple[str, str] | None
                  ) -> tuple[float, float] | None:
    """(heading, length) of the way `leg` drives, if both ends are on this map."""
    if leg is None or not all(floor_map.is_tag(end) for end in leg):
        return None
    (x0, y0), (x1, y1) = (floor_map.tag_position_m(end) for end in leg)
    length = math.hypot(x1 - x0, y1 - y0)
    return (math.atan2(y1 - y0, x1 - x0), length) if length > 0 else None


def start_estimate(start: StartQueue | None, floor_map: FloorMap, search_sigmas: float,
                   default_theta: float) -> Estimate | None:
    """Where the localizer starts in a run that carries on a crashed one (None: not such a
    run; the ordinary start pose). The first mission's plan when it resumes one: its
    checkpoint (sigma at least MIN_SIGMA_M), else the journal's last verification with a
    sigma that covers the corridor it was on (the relocation scan searches
    `search_sigmas` of them), else the last node or the source. With no plan, the last
    checkpoint, if any."""
    if start is None or start.continues_run is None:
        return None
    plan = start.entries[0].resume if start.entries else None
    checkpoint = start.checkpoint
    calibration = None if checkpoint is None else checkpoint.calibration
    if plan is None:
        if checkpoint is None:
            return None
        pose, sigma, sigma_heading = checkpoint.start()
        return Estimate(*pose, sigma, sigma_heading, "checkpoint", calibration)
    if plan.pose_from == "checkpoint" and plan.pose is not None:
        assert plan.sigma_m is not None and plan.sigma_heading_deg is not None
        return Estimate(*plan.pose, plan.sigma_m, plan.sigma_heading_deg, "checkpoint",
                        calibration)
    progress = plan.progress
    if calibration is None:  # the checkpoint lost: the journal's, a little older
        calibration = progress.calibration
    leg = _leg_geometry(floor_map, progress.leg)
    sigma = MIN_SIGMA_M * 2
    if leg is not None:  # somewhere along it: the scan must cover the whole corridor
        sigma = min(MAX_SIGMA_M, max(sigma, leg[1] / search_sigmas))
    if plan.pose is not None:
        x, y, theta = plan.pose
        source = "journal"
    else:
        node = progress.last_node
        if node is None or not floor_map.is_tag(node):
            node = start.entries[0].mission.source
        x, y = floor_map.tag_position_m(node)
        theta, source = default_theta, "map"
    if leg is not None:
        theta = leg[0]
    return Estimate(x, y, theta, sigma, JOURNAL_SIGMA_HEADING_DEG, source, calibration)


def open_for_restart(cfg: AlphaNConfig, path: Path, config: str | None = None) -> Journal:
    """`alpha-n run`'s journal: opened with the restart rules of `cfg` (the policy, the
    config's missions, the last pose checkpoint in the state directory). After a fresh
    start the last chain's checkpoints are removed (they say nothing of this run)."""
    from alpha_n_daemon.config import check_mission
    from alpha_n_daemon.runtime.journal import Journal

    state_dir = Path(path).parent

    def check(raw: dict[str, Any]) -> MissionConfig:
        return check_mission(raw, cfg.map)

    journal = Journal.open(path, config=config, restart=RestartRules(
        cfg.runtime.on_restart, cfg.missions, check, read_checkpoint(state_dir)))
    if journal.start is not None and journal.start.continues_run is None:
        forget_saved_state(state_dir)
    return journal
