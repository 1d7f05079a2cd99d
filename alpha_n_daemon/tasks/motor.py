"""The motor speed loop: holds each wheel at its commanded RPM.

Every period (on the loop's clock): read the encoders, estimate each wheel's RPM, run the
wheel's PID toward the newest command, drive the outputs, publish the wheel state.
Safety: a command older than `command_timeout_s` means the executor is gone or stuck, so the
outputs go to zero (not through the ramp); a wheel driven but not turning is a stall (fault);
whatever ends this task (cancellation, a driver error), the motors are stopped first.
"""

from __future__ import annotations

import asyncio

import structlog

from alpha_n_daemon.control.pid import StallDetector, WheelSpeedController
from alpha_n_daemon.control.rpm_estimator import RpmEstimator
from alpha_n_daemon.drivers.base import DriverError, EncoderReading, MotorDriver
from alpha_n_daemon.messages import Fault, WheelState
from alpha_n_daemon.motors.config import MotorsConfig
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.timing import PeriodStats, timer_lead_s
from alpha_n_daemon.runtime.workers import DeviceWorker

log = structlog.get_logger("motor")


class MotorStallError(DriverError):
    pass


class SpeedLoop:
    def __init__(self, driver: MotorDriver, worker: DeviceWorker, cfg: MotorsConfig, bus: Bus,
                 lag_warn_s: float):
        self.driver = driver
        self.worker = worker
        self.cfg = cfg
        self.bus = bus
        self.lag_warn_s = lag_warn_s
        self.period_s = 1.0 / cfg.speed_loop.rate_hz
        self.stats = PeriodStats()
        loop_cfg = cfg.speed_loop
        cpr = driver.counts_per_wheel_rev
        self.estimators = [RpmEstimator(cpr, loop_cfg.window_s) for _ in range(2)]
        self.controllers = [WheelSpeedController(loop_cfg, cfg.max_rpm) for _ in range(2)]
        self.stall = [StallDetector(loop_cfg.stall_timeout_s, loop_cfg.stall_min_duty)
                      for _ in range(2)]
        self._commanded = False  # was the last command fresh?

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        lead = timer_lead_s(loop)
        try:
            due = loop.time()
            while True:
                due += self.period_s
                await asyncio.sleep(due - lead - loop.time())
                now = loop.time()
                late = now - due
                self.stats.add(late)
                if late > self.lag_warn_s:
                    log.warning("loop_lag", late_ms=round(late * 1e3, 2),
                                period_ms=round(self.period_s * 1e3, 2))
                if late > self.period_s:  # fell a whole period behind: do not try to catch up
                    self.stats.overruns += 1
                    due = now
                await self._period(now)
        finally:
            self.driver.stop()  # motors off first, whatever ended the loop
            # A set_outputs still running on the worker thread could undo that stop: queue
            # another stop behind it on the same worker (one thread per device).
            try:
                await asyncio.wait_for(asyncio.shield(self.worker.call(self.driver.stop)), 1.0)
            except (TimeoutError, DriverError, asyncio.CancelledError):
                pass

    async def _period(self, now: float) -> None:
        loop = asyncio.get_running_loop()

        def read() -> tuple[EncoderReading, float]:
            # timestamped where it is read: the worker thread may start it late
            return self.driver.read_encoders(), loop.time()

        reading, read_at = await self.worker.call(read)
        counts = (reading.left_counts, reading.right_counts)
        intervals = (reading.left_edge_interval_s, reading.right_edge_interval_s)
        sampled = read_at - reading.age_s  # when the counts were taken, on the loop's clock
        rpm = [est.update(c, sampled, iv)
               for est, c, iv in zip(self.estimators, counts, intervals)]

        cmd = self.bus.wheel_commands.value
        if cmd is not None and now - cmd.issued_at <= self.cfg.speed_loop.command_timeout_s:
            self._commanded = True
            targets = (cmd.left_rpm, cmd.right_rpm)
            duties = [c.update(t, r, self.period_s)
                      for c, t, r in zip(self.controllers, targets, rpm)]
        else:  # no fresh command
            if self._commanded:
                log.warning("command_timeout", detail="no fresh wheel command: motors off")
            self._commanded = False
            for c, r in zip(self.controllers, rpm):
                c.reset(r)  # a coasting wheel: ramp on from its speed, not from 0
            duties = [0.0, 0.0]
        for side, detector, duty, count in zip(("left", "right"), self.stall, duties, counts):
            if detector.update(duty, count, now):
                self.driver.stop()
                message = (f"{side} wheel stalled: driven at duty {duty:.2f} but its encoder "
                           f"did not move for {detector.stall_timeout_s:g} s")
                self.bus.faults.publish_nowait(Fault("motor", message, now))
                raise MotorStallError(message)
        await self.worker.call(self.driver.set_outputs, duties[0], duties[1])
        self.bus.wheel_states.publish(
            WheelState(rpm[0], rpm[1], duties[0], duties[1], counts[0], counts[1], now))
