"""Gyro sampling: read the yaw rate on the gyro's worker at `[imu] rate_hz`, integrate it
(trapezoid rule) and publish the angle, so the pose filter takes the heading change between
any two wheel readings from it.

A failed read is counted and skipped; a gyro that fails for `MAX_SILENT_S` in a row is given
up (logged as an error): the pose filter falls back to the wheels' heading once the gyro's
samples go stale, so the robot carries on without it.
"""

from __future__ import annotations

import asyncio

import structlog

from alpha_n_daemon.drivers.base import DriverError
from alpha_n_daemon.drivers.gyro import Gyro
from alpha_n_daemon.messages import GyroState
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("imu")

#: a gyro that gives no reading for this long is given up
MAX_SILENT_S = 1.0


class GyroIntegrator:
    def __init__(self, gyro: Gyro, worker: DeviceWorker, rate_hz: float, bus: Bus):
        self.gyro = gyro
        self.worker = worker
        self.period = 1.0 / rate_hz
        self.bus = bus
        self.errors = 0
        self.angle_rad = 0.0

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        last: tuple[float, float] | None = None  # (rate, t) of the previous reading
        last_ok = loop.time()
        while True:
            due = max(due + self.period, loop.time())
            await asyncio.sleep(due - loop.time())
            try:
                rate = await self.worker.call(self.gyro.read_rate_z)
            except DriverError as exc:
                self.errors += 1
                if loop.time() - last_ok > MAX_SILENT_S:
                    log.error("gyro_lost", error=str(exc), errors=self.errors,
                              detail="carrying on with the wheels' heading")
                    await asyncio.Event().wait()  # stay up: the task is not a fault
                    return
                last = None  # a gap: do not integrate across it
                continue
            now = loop.time()
            last_ok = now
            if last is not None:
                self.angle_rad += 0.5 * (rate + last[0]) * (now - last[1])
            last = (rate, now)
            self.bus.gyro.publish(GyroState(self.angle_rad, rate, now))
