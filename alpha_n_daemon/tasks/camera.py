"""Camera capture and obstacle detection: newest frame -> detector -> obstacle report.

Capture runs on the camera's worker, inference on the detector's (threads on the robot), so
the event loop (and with it the speed loop) never waits for either. Each period the task
takes the newest frame (a camera that keeps only its latest frame says how old it is),
runs the detector on it and publishes an `ObstacleReport` on `bus.obstacles`: CLEAR or
BLOCKED (perception.path_assessment), the nearest obstacle ahead, the frame's capture time
on the loop clock (so `report.age(now)` is the frame's age) and the inference latency.

With a `FreeSpaceStage` (`[camera] free_space` not "off") the class-agnostic free-space
check (detection.free_space) runs on the same frame, on the detector's worker right after
the detector, and the report fuses the two (`[camera] free_space`) and says what each
said (`report.sources`). It looks along the path corridor up to its range, or up to a
margin short of the first of the map's walls ahead for the pose on `bus.pose` (a known
wall is where the floor stops, not an obstacle).

A camera that fails (DriverError: cannot open, no frame within its timeout, end of a video
file) makes the report UNKNOWN, which the executor treats as blocked; the task then tries
again after a back-off that doubles per failure up to a cap, and the camera driver reopens
its source on that next read. A detector that raises is a bug, not a camera fault: it
propagates and the supervisor stops the robot.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import structlog

from alpha_n_daemon.drivers.base import Camera, DriverError, ObstacleDetector
from alpha_n_daemon.messages import ObstacleReport, PathState, Pose, Sighting
from alpha_n_daemon.perception.path_assessment import assess_path, unknown_report
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("camera")


@runtime_checkable
class AgedFrameSource(Protocol):
    """A camera that can say how old its newest frame is (drivers.opencv_camera)."""

    def read_latest(self): ...  # -> LatestFrame(image, age_s, seq, skipped)


class FreeSpaceCheck(Protocol):
    """What the stage needs of `detection.free_space.FreeSpaceChecker`."""

    range_m: float

    def check(self, image: np.ndarray, range_m: float | None = None) -> Any: ...


class WallsAhead(Protocol):
    """What the stage needs of `perception.known_walls.KnownWalls`."""

    def distance_ahead(self, x: float, y: float, heading: float, lens_offset_m: float,
                       half_width_m: float) -> float: ...


@dataclass
class FreeSpaceStage:
    """The free-space check as the camera task runs it: the checker, the fusion rule
    (`[camera] free_space`), the map's walls (None: none known) and where the lens is."""

    checker: FreeSpaceCheck
    fusion: str
    walls: WallsAhead | None = None
    lens_offset_m: float = 0.0
    wall_margin_m: float = 0.3

    def range_for(self, pose: Pose | None, half_width_m: float) -> float:
        """How far ahead of the lens to look: the range, or short of a known wall."""
        if self.walls is None or pose is None:
            return self.checker.range_m
        wall = self.walls.distance_ahead(pose.x, pose.y, pose.theta, self.lens_offset_m,
                                         half_width_m)
        return max(0.0, min(self.checker.range_m, wall - self.wall_margin_m))


@dataclass
class CameraTaskStats:
    frames: int = 0  # frames that went through the detector
    failures: int = 0  # failed camera reads (each one published an UNKNOWN report)
    recoveries: int = 0  # times the camera came back after failing
    frames_skipped: int = 0  # camera frames never processed (newer ones came first)
    #: the back-off after each of the latest failures (bounded: a camera may stay unplugged)
    retry_delays_s: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    last_latency_s: float = 0.0
    last_frame_age_s: float = 0.0  # frame age when its report was published
    max_frame_age_s: float = 0.0
    #: with the free-space check: frames it found the path blocked, frames on which it
    #: and the detector disagreed (blocked vs not), and its own cost on the last frame
    free_space_blocked: int = 0
    disagreements: int = 0
    last_free_space_s: float = 0.0


class CameraTask:
    """One camera + one detector -> `bus.obstacles` (see the module doc).

    `corridor_half_width_m` and `stop_distance_m` define "in the path": a sighting whose
    width reaches within the half-width of the centre line, nearer than the stop distance.
    """

    def __init__(self, camera: Camera, camera_worker: DeviceWorker, detector: ObstacleDetector,
                 detector_worker: DeviceWorker, bus: Bus, period_s: float,
                 corridor_half_width_m: float, stop_distance_m: float,
                 backoff_initial_s: float = 0.25, backoff_max_s: float = 8.0,
                 summary_every_s: float = 30.0, free_space: FreeSpaceStage | None = None):
        if backoff_max_s < backoff_initial_s:
            raise ValueError("CameraTask: backoff_max_s must be at least backoff_initial_s")
        self.camera = camera
        self.camera_worker = camera_worker
        self.detector = detector
        self.detector_worker = detector_worker
        self.bus = bus
        self.period_s = period_s
        self.half_width = corridor_half_width_m
        self.stop_distance = stop_distance_m
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.summary_every_s = summary_every_s
        self.free_space = free_space if free_space is not None and free_space.fusion != "off" \
            else None
        self.stats = CameraTaskStats()

    # kept for the supervisor's logs and older callers
    @property
    def frames(self) -> int:
        return self.stats.frames

    @property
    def failures(self) -> int:
        return self.stats.failures

    def _read(self) -> tuple[np.ndarray, float, int]:
        """(image, age in seconds, frames skipped); runs on the camera's worker."""
        if isinstance(self.camera, AgedFrameSource):
            frame = self.camera.read_latest()
            return frame.image, frame.age_s, frame.skipped
        return self.camera.read(), 0.0, 0

    def _perceive(self, image: np.ndarray, pose: Pose | None
                  ) -> tuple[list[Sighting], Sighting | None, float | None]:
        """Detector, then the free-space check (when on); runs on the detector's worker.
        Returns (detector sightings, the check's sighting, the range it looked at)."""
        sightings = self.detector.detect(image)
        stage = self.free_space
        if stage is None:
            return sightings, None, None
        reach = stage.range_for(pose, self.half_width)
        start = time.perf_counter()
        result = stage.checker.check(image, reach)
        self.stats.last_free_space_s = time.perf_counter() - start
        return sightings, result.sighting(), reach

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        backoff = self.backoff_initial_s
        failing_since: float | None = None
        next_summary = loop.time() + self.summary_every_s
        due = loop.time()
        while True:
            due = max(due + self.period_s, loop.time())
            await asyncio.sleep(due - loop.time())
            try:
                image, age_s, skipped = await self.camera_worker.call(self._read)
            except DriverError as exc:
                now = loop.time()
                self.stats.failures += 1
                self.stats.retry_delays_s.append(backoff)
                failing_since = now if failing_since is None else failing_since
                self.bus.obstacles.publish(unknown_report(now))
                log.warning("camera_failed", error=str(exc), failures=self.stats.failures,
                            failing_for_s=round(now - failing_since, 2),
                            retry_in_s=round(backoff, 3))
                await asyncio.sleep(backoff)
                backoff = min(self.backoff_max_s, backoff * 2)
                due = loop.time() - self.period_s  # retry right after the back-off
                continue
            read_at = loop.time()
            if failing_since is not None:
                self.stats.recoveries += 1
                log.info("camera_recovered", after_s=round(read_at - failing_since, 2))
                failing_since = None
            backoff = self.backoff_initial_s
            captured = read_at - age_s
            sightings, free, reach = await self.detector_worker.call(
                self._perceive, image, self.bus.pose.value)
            now = loop.time()
            report = assess_path(sightings, self.half_width, self.stop_distance, captured,
                                 now - read_at, now, free_space=free, free_space_range_m=reach,
                                 fusion=self.free_space.fusion if self.free_space else "off")
            self._count(report, skipped)
            self.bus.obstacles.publish(report)
            if now >= next_summary:
                next_summary = now + self.summary_every_s
                log.info("camera_summary", frames=self.stats.frames,
                         skipped=self.stats.frames_skipped, failures=self.stats.failures,
                         latency_ms=round(report.latency_s * 1e3, 1),
                         frame_age_ms=round(report.age(now) * 1e3, 1),
                         max_frame_age_ms=round(self.stats.max_frame_age_s * 1e3, 1),
                         **self._free_space_summary())

    def _free_space_summary(self) -> dict[str, Any]:
        if self.free_space is None:
            return {}
        s = self.stats
        return {"fusion": self.free_space.fusion, "free_space_blocked": s.free_space_blocked,
                "disagreements": s.disagreements,
                "free_space_ms": round(s.last_free_space_s * 1e3, 2)}

    def _count(self, report: ObstacleReport, skipped: int) -> None:
        s = self.stats
        if report.sources:
            states = {v.source: v.state for v in report.sources}
            s.free_space_blocked += states.get("free_space") is PathState.BLOCKED
            s.disagreements += len(set(states.values())) > 1
        s.frames += 1
        s.frames_skipped += skipped
        s.last_latency_s = report.latency_s
        s.last_frame_age_s = report.age(report.t)
        s.max_frame_age_s = max(s.max_frame_age_s, s.last_frame_age_s)
