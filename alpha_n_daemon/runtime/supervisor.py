"""The supervisor: builds the drivers, runs every task in one TaskGroup, owns shutdown.

Safety first: on a task failure, a SIGTERM/SIGINT or any unhandled error the motors are
commanded to zero *before* anything else happens (synchronously, on the loop thread), then
the daemon shuts down in order:

  1. the TaskGroup cancels every task (each task's own `finally` runs; the speed loop's
     stops the motors once more);
  2. the mission report is written (partial missions included: nothing is lost);
  3. each driver is closed through its worker, with a time limit per stage; a driver that
     does not close in time is named in the log;
  4. the workers are shut down.

Exit codes: 0 when asked to stop or when every mission completed, 1 on a fault,
6 when the missions ran but one of them failed (see exit_codes.py).
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Awaitable, Callable
from pathlib import Path

import structlog

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.mission_report import write_report
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import Devices, build_devices, metres_per_count, start_heading_rad
from alpha_n_daemon.runtime.notify import SystemdNotifier
from alpha_n_daemon.tasks.camera import CameraTask
from alpha_n_daemon.tasks.executor import MissionContext, PathExecutor
from alpha_n_daemon.tasks.localization import Localizer
from alpha_n_daemon.tasks.motor import SpeedLoop
from alpha_n_daemon.tasks.rfid import RfidPoller

log = structlog.get_logger("supervisor")


class _StopRequested(Exception):
    """Raised inside the TaskGroup to end it (3.11's TaskGroup has no cancel())."""


class TaskFailed(Exception):
    def __init__(self, name: str, error: BaseException):
        super().__init__(f"task {name!r} failed: {type(error).__name__}: {error}")
        self.name = name
        self.error = error


class Daemon:
    def __init__(self, cfg: AlphaNConfig, report_path: str | Path | None = None,
                 context: MissionContext | None = None,
                 devices_factory: Callable[..., Devices] = build_devices):
        self.cfg = cfg
        self.report_path = report_path
        self.context = context or MissionContext()
        self.devices_factory = devices_factory
        self.notifier = SystemdNotifier()
        self.bus = Bus()
        self.map = FloorMap.from_config(cfg.map)
        self.devices: Devices | None = None
        self.executor: PathExecutor | None = None
        self.speed_loop: SpeedLoop | None = None
        self.rfid_poller: RfidPoller | None = None
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self.exit_code = exit_codes.OK

    # ------------------------------------------------------------------ control

    def request_stop(self, reason: str) -> None:
        self.emergency_stop(reason)
        if not self._stop.is_set():
            self._stop_reason = reason
            self._stop.set()

    def emergency_stop(self, reason: str) -> None:
        """Motors to zero now: the first thing done on any stop or fault."""
        if self.devices is not None:
            try:
                self.devices.motors.stop()
            except Exception as exc:  # noqa: BLE001 - stopping must never raise past here
                log.error("motor_stop_failed", error=str(exc))
        log.warning("motors_stopped", reason=reason)

    # ------------------------------------------------------------------ run

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self.devices = devices = self.devices_factory(self.cfg, self.map, loop)
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.request_stop, f"signal {sig.name}")
        try:
            tasks = self._tasks(devices, loop)
            try:
                async with asyncio.TaskGroup() as group:
                    for name, work, forever in tasks:
                        group.create_task(self._guard(name, work, forever), name=name)
                    group.create_task(self._wait_for_stop(), name="stopper")
                    self.notifier.ready()
                    log.info("daemon_started", backend=self.cfg.runtime.backend,
                             tasks=[t[0] for t in tasks], missions=len(self.cfg.missions))
            except* _StopRequested:
                log.info("daemon_stopping", reason=self._stop_reason)
            except* TaskFailed as group:
                for failure in group.exceptions:
                    log.error("task_failed", task=failure.name, error=str(failure.error))
                self.exit_code = exit_codes.FAULT
        except BaseException:
            self.emergency_stop("unhandled error")
            self.exit_code = exit_codes.FAULT
            raise
        finally:
            await self._shutdown(devices)
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)
        return self.exit_code

    def _tasks(self, devices: Devices, loop: asyncio.AbstractEventLoop):
        cfg = self.cfg
        start_node = cfg.missions[0].source if cfg.missions else self.map.nodes[0].id
        x, y = self.map.position_m(start_node)
        start = Pose(x, y, start_heading_rad(cfg, self.map), loop.time())
        self.speed_loop = SpeedLoop(devices.motors, devices.motor_worker, cfg.motors, self.bus,
                                    cfg.runtime.loop_lag_warn_ms / 1e3)
        localizer = Localizer(self.bus, self.map, start,
                              metres_per_count(cfg, devices.motors.counts_per_wheel_rev),
                              cfg.robot.track_width_m, cfg.rfid)
        self.rfid_poller = RfidPoller(devices.rfid, devices.rfid_worker, cfg.rfid, self.bus)
        camera = CameraTask(devices.camera, devices.camera_worker, devices.detector,
                            devices.detector_worker, self.bus,
                            cfg.simulation.camera_period_s if cfg.runtime.backend == "sim"
                            else cfg.camera.period_s,
                            corridor_half_width_m=cfg.robot.radius_m + 0.05,
                            stop_distance_m=cfg.robot.stop_distance_m,
                            backoff_initial_s=cfg.camera.reconnect_initial_s,
                            backoff_max_s=cfg.camera.reconnect_max_s)
        world = devices.world
        self.executor = PathExecutor(cfg, self.map, self.bus, lambda: localizer.distance_m,
                                     world,
                                     self.context, localizer.relocate_to)
        return [
            ("motor", self.speed_loop.run, True),
            ("localization", localizer.run, True),
            ("rfid", self.rfid_poller.run, True),
            ("camera", camera.run, True),
            ("executor", self._run_missions, False),
            ("housekeeping", self._housekeeping, True),
        ]

    async def _guard(self, name: str, work: Callable[[], Awaitable[object]], forever: bool) -> None:
        try:
            await work()
        except asyncio.CancelledError:
            raise
        except BaseException as exc:
            self.emergency_stop(f"task {name} failed")
            raise TaskFailed(name, exc) from exc
        if forever:
            self.emergency_stop(f"task {name} ended")
            raise TaskFailed(name, RuntimeError("ended unexpectedly"))

    async def _wait_for_stop(self) -> None:
        await self._stop.wait()
        raise _StopRequested()

    async def _run_missions(self) -> None:
        assert self.executor is not None
        results = await self.executor.run()
        self._write_report()
        if any(r.status != "completed" for r in results):
            self.exit_code = exit_codes.MISSION_FAILED
        if self.cfg.runtime.exits_when_done:
            self.request_stop("missions done")
        else:
            log.info("missions_done", detail="staying up until stopped")
            await asyncio.Event().wait()

    async def _housekeeping(self) -> None:
        """systemd watchdog pings while the speed loop is alive; periodic telemetry."""
        loop = asyncio.get_running_loop()
        interval = self.notifier.watchdog_interval_s or 5.0
        while True:
            await asyncio.sleep(interval)
            state = self.bus.wheel_states.value
            alive = state is not None and loop.time() - state.t < 1.0
            if alive:
                self.notifier.watchdog()
            pose = self.bus.pose.value
            if pose is not None:
                log.debug("telemetry", x=round(pose.x, 3), y=round(pose.y, 3),
                          theta=round(pose.theta, 3), speed_loop_alive=alive)

    # ------------------------------------------------------------------ shutdown

    async def _shutdown(self, devices: Devices) -> None:
        self.notifier.stopping()
        self.emergency_stop("shutdown")
        self._write_report()
        timeout = self.cfg.runtime.shutdown_stage_timeout_s
        for name, device, worker in (("camera", devices.camera, devices.camera_worker),
                                     ("rfid", devices.rfid, devices.rfid_worker),
                                     ("motors", devices.motors, devices.motor_worker)):
            try:
                await asyncio.wait_for(worker.call(device.close), timeout)
            except TimeoutError:
                log.error("driver_close_timeout", driver=name, timeout_s=timeout)
            except Exception as exc:  # noqa: BLE001 - keep closing the others
                log.error("driver_close_failed", driver=name, error=str(exc))
        for worker in devices.workers():
            worker.shutdown()
        if self.speed_loop is not None:
            log.info("speed_loop_timing", **self.speed_loop.stats.summary_ms())
        log.info("daemon_stopped", exit_code=self.exit_code)

    def _write_report(self) -> None:
        if self.report_path is None or self.executor is None:
            return
        extra = {}
        if self.speed_loop is not None:
            extra["speed_loop_period_error"] = self.speed_loop.stats.summary_ms()
        if self.rfid_poller is not None:
            extra["rfid"] = {"polls": self.rfid_poller.polls, "published": self.rfid_poller.published,
                             "errors": dict(self.rfid_poller.errors)}
        write_report(self.report_path, self.executor.results, extra)
