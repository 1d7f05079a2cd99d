"""Camera capture and obstacle detection: newest frame -> detector -> obstacle report.

Capture runs on the camera's worker, inference on the detector's (threads on the robot), so
the event loop (and with it the speed loop) never waits for either. Each period the task
takes the newest frame (a camera that keeps only its latest frame says how old it is),
runs the detector on it and publishes an `ObstacleReport` on `bus.obstacles`: CLEAR or
BLOCKED (perception.path_assessment), the nearest obstacle ahead, the frame's capture time
on the loop clock (so `report.age(now)` is the frame's age) and the inference latency.

A camera that fails (DriverError: cannot open, no frame within its timeout, end of a video
file) makes the report UNKNOWN, which the executor treats as blocked; the task then tries
again after a back-off that doubles per failure up to a cap, and the camera driver reopens
its source on that next read. A detector that raises is a bug, not a camera fault: it
propagates and the supervisor stops the robot.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import structlog

from alpha_n_daemon.drivers.base import Camera, DriverError, ObstacleDetector
from alpha_n_daemon.messages import ObstacleReport
from alpha_n_daemon.perception.path_assessment import assess_path, unknown_report
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("camera")


@runtime_checkable
class AgedFrameSource(Protocol):
    """A camera that can say how old its newest frame is (drivers.opencv_camera)."""

    def read_latest(self): ...  # -> LatestFrame(image, age_s, seq, skipped)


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


class CameraTask:
    """One camera + one detector -> `bus.obstacles` (see the module doc).

    `corridor_half_width_m` and `stop_distance_m` define "in the path": a sighting whose
    width reaches within the half-width of the centre line, nearer than the stop distance.
    """

    def __init__(self, camera: Camera, camera_worker: DeviceWorker, detector: ObstacleDetector,
                 detector_worker: DeviceWorker, bus: Bus, period_s: float,
                 corridor_half_width_m: float, stop_distance_m: float,
                 backoff_initial_s: float = 0.25, backoff_max_s: float = 8.0,
                 summary_every_s: float = 30.0):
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
            sightings = await self.detector_worker.call(self.detector.detect, image)
            now = loop.time()
            report = assess_path(sightings, self.half_width, self.stop_distance, captured,
                                 now - read_at, now)
            self._count(report, skipped)
            self.bus.obstacles.publish(report)
            if now >= next_summary:
                next_summary = now + self.summary_every_s
                log.info("camera_summary", frames=self.stats.frames,
                         skipped=self.stats.frames_skipped, failures=self.stats.failures,
                         latency_ms=round(report.latency_s * 1e3, 1),
                         frame_age_ms=round(report.age(now) * 1e3, 1),
                         max_frame_age_ms=round(self.stats.max_frame_age_s * 1e3, 1))

    def _count(self, report: ObstacleReport, skipped: int) -> None:
        s = self.stats
        s.frames += 1
        s.frames_skipped += skipped
        s.last_latency_s = report.latency_s
        s.last_frame_age_s = report.age(report.t)
        s.max_frame_age_s = max(s.max_frame_age_s, s.last_frame_age_s)
