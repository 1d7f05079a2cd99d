"""Camera capture and obstacle detection: newest frame -> detector -> obstacle report.

Capture runs on the camera's worker, inference on the detector's (threads on the robot), so
the event loop (and with it the speed loop) never waits for either. A camera that fails is
reported as UNKNOWN (the executor stops for unknown) and retried with back-off.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import numpy as np
import structlog

from alpha_n_daemon.drivers.base import Camera, DriverError
from alpha_n_daemon.messages import Sighting
from alpha_n_daemon.perception.path_assessment import assess_path, unknown_report
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("camera")


class ObstacleDetector(Protocol):
    def detect(self, image: np.ndarray) -> list[Sighting]: ...


class CameraTask:
    def __init__(self, camera: Camera, camera_worker: DeviceWorker, detector: ObstacleDetector,
                 detector_worker: DeviceWorker, bus: Bus, period_s: float,
                 corridor_half_width_m: float, stop_distance_m: float,
                 max_backoff_s: float = 5.0):
        self.camera = camera
        self.camera_worker = camera_worker
        self.detector = detector
        self.detector_worker = detector_worker
        self.bus = bus
        self.period_s = period_s
        self.half_width = corridor_half_width_m
        self.stop_distance = stop_distance_m
        self.max_backoff_s = max_backoff_s
        self.frames = 0
        self.failures = 0

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        backoff = self.period_s
        due = loop.time()
        while True:
            due = max(due + self.period_s, loop.time())
            await asyncio.sleep(due - loop.time())
            try:
                image = await self.camera_worker.call(self.camera.read)
            except DriverError as exc:
                self.failures += 1
                self.bus.obstacles.publish(unknown_report(loop.time()))
                log.warning("camera_failed", error=str(exc), retry_in_s=round(backoff, 2))
                await asyncio.sleep(backoff)
                backoff = min(self.max_backoff_s, backoff * 2)
                continue
            backoff = self.period_s
            captured = loop.time()
            sightings = await self.detector_worker.call(self.detector.detect, image)
            now = loop.time()
            self.frames += 1
            self.bus.obstacles.publish(assess_path(
                sightings, self.half_width, self.stop_distance, captured, now - captured, now))
