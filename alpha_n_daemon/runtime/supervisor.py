"""The supervisor: builds the drivers, runs every task in one TaskGroup, owns shutdown.

Safety first: on a task failure, a SIGTERM/SIGINT or any unhandled error the motors are
commanded to zero *before* anything else happens (synchronously, on the loop thread), then
the daemon shuts down in order:

  1. the TaskGroup cancels every task (each task's own `finally` runs; the speed loop's
     stops the motors once more);
  2. the motors are stopped once more and the mission report is written (partial missions
     included: nothing is lost); the journal, when there is one, gets the same run-level
     figures the report gets;
  3. each device is closed through its worker, with a time limit per stage, in the reverse
     of the order it was opened (gyro, detector, camera, RFID, then the motors); a device
     that does not close in time is named in the log; each worker is shut down right after
     its device is closed;
  4. the journal (runtime/journal.py) records the exit status and is flushed and closed,
     within the stage's time limit: the only time the loop waits on its disk.

Steps 2 to 4 are one `AsyncExitStack`: the journal is pushed on it first, each device (and
its worker) as soon as the factory hands it over, and step 2 after them all, so it runs
first.
That holds on every way out: a normal end, a fault, a signal, or an exception while the
daemon is still starting (after some devices were opened). A factory that fails half-way
closes what it had opened itself (build_robot_devices: last opened, first closed).

Signals: SIGTERM and SIGINT never take their default action (death by signal, or a
KeyboardInterrupt traceback) from the moment `StopSignals.install()` runs (`alpha-n run`
does that first thing) until the process exits. While the daemon runs, each one is a
`request_stop` on the loop; before that it is recorded, and one that came during start-up
(loading the config, building the drivers) stops the daemon before any task starts; after
shutdown one changes nothing: the exit status stays the one logged in `daemon_stopped`.

Exit codes (exit_codes.py): 1 on a fault (a task failed, a stop of the motors failed, the
final report could not be written, the journal lost records); otherwise 0 when asked to
stop (a signal: a service stopped by systemd is not a failed unit, whatever its missions
did; they are in the report), 0 when the missions ended and every one completed, 6 when
the missions ended and one of them failed.

The control API (api/: the socket `alpha-n run` binds when `[runtime] control_api` is on)
is one more task, `control_api`, on the same loop. With it the executor's queue never ends
(it waits for submitted missions), so the daemon exits only when asked to (0) or on a
fault (1). With or without it, the report is rewritten after each mission, and at the end.

A run that carries on a crashed one (the journal's start queue says so; runtime/resume.py,
docs/resume.md) starts the localizer from the robot's last pose checkpoint (or the
journal's last verification), with the calibration it had learned, and in simulation puts
the simulated world where the killed daemon's robot stood.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import structlog

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.localization.pose_filter import GyroModel
from alpha_n_daemon.messages import Pose
from alpha_n_daemon.mission_report import embedded_map, write_report
from alpha_n_daemon.planning import FloorMap
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.devices import Devices, build_devices, metres_per_count, start_pose
from alpha_n_daemon.runtime.journal import Journal
from alpha_n_daemon.runtime.logging import MissionContext
from alpha_n_daemon.runtime.notify import SystemdNotifier
from alpha_n_daemon.runtime.resume import (
    Checkpointer,
    Estimate,
    restore_calibration,
    restore_world,
    start_estimate,
)
from alpha_n_daemon.runtime.workers import DeviceWorker
from alpha_n_daemon.tasks.camera import CameraTask
from alpha_n_daemon.tasks.executor import PathExecutor
from alpha_n_daemon.tasks.imu import GyroIntegrator
from alpha_n_daemon.tasks.localization import Localizer
from alpha_n_daemon.tasks.motor import SpeedLoop
from alpha_n_daemon.tasks.rfid import RfidPoller

if TYPE_CHECKING:
    from alpha_n_daemon.api.listener import ControlSocket

log = structlog.get_logger("supervisor")

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
#: the reason of a stop asked for by the missions' end (exit 6 if one failed)
MISSIONS_DONE = "missions done"


class _StopRequested(Exception):
    """Raised inside the TaskGroup to end it (3.11's TaskGroup has no cancel())."""


class TaskFailed(Exception):
    def __init__(self, name: str, error: BaseException):
        super().__init__(f"task {name!r} failed: {type(error).__name__}: {error}")
        self.name = name
        self.error = error


class StopSignals:
    """SIGTERM/SIGINT from start-up until the process exits.

    `install()` sets, once, a handler that records the signal: from then on neither signal
    takes its default action (death, or a KeyboardInterrupt traceback), and the handler is
    never swapped again until `restore()` (no moment with the default action in between:
    with other threads in the process a signal may be delivered to any of them, so
    blocking it in the main thread while swapping would not do). `attach(loop, callback)`
    also routes each signal to the event loop, the way asyncio's add_signal_handler does
    (the C-level handler writes the signal's number to a wake-up socket the loop reads) but
    without that method's reset to the default action on removal: the callback runs on the
    loop, where stopping the motors is safe. `detach()` ends the routing; a later signal is
    recorded only. `ignore()`, when the process is about to exit, has both signals ignored,
    so the exit status stays the one logged. `restore()` puts back the handlers from before
    `install()`, for a daemon run inside another program (the tests).

    Only the main thread can set signal handlers; elsewhere every method does nothing.
    """

    def __init__(self) -> None:
        self.received: list[str] = []
        self._previous: dict[int, Any] | None = None
        #: (loop, wake-up socket's reading end, its writing end, the previous wake-up fd)
        self._attached: tuple[asyncio.AbstractEventLoop, socket.socket, socket.socket,
                              int] | None = None

    @property
    def installed(self) -> bool:
        return self._previous is not None

    def _record(self, signum: int, frame: object) -> None:
        # Runs between two bytecodes of the main thread: record only (no logging, no I/O).
        self.received.append(signal.Signals(signum).name)

    def install(self) -> None:
        if self.installed or threading.current_thread() is not threading.main_thread():
            return
        self._previous = {sig: signal.signal(sig, self._record) for sig in STOP_SIGNALS}

    def attach(self, loop: asyncio.AbstractEventLoop, callback: Callable[[str], None]) -> None:
        if not self.installed or self._attached is not None:
            return
        reader, writer = socket.socketpair()
        reader.setblocking(False)
        writer.setblocking(False)
        previous_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
        loop.add_reader(reader.fileno(), self._dispatch, reader, callback)
        self._attached = (loop, reader, writer, previous_fd)

    @staticmethod
    def _dispatch(reader: socket.socket, callback: Callable[[str], None]) -> None:
        try:
            data = reader.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        for signum in data:
            if signum in STOP_SIGNALS:
                callback(f"signal {signal.Signals(signum).name}")

    def detach(self) -> None:
        attached, self._attached = self._attached, None
        if attached is None:
            return
        loop, reader, writer, previous_fd = attached
        signal.set_wakeup_fd(previous_fd)
        loop.remove_reader(reader.fileno())
        reader.close()
        writer.close()

    def ignore(self) -> None:
        """The process is about to exit: from now on both signals are ignored. (Python's
        finalization puts the default action back for every signal with a Python-level
        handler, so a signal in the last milliseconds of the exit would still kill the
        process, with -SIGTERM as its status; ignored signals it leaves alone.)"""
        self.detach()
        if self.installed:
            for sig in STOP_SIGNALS:
                signal.signal(sig, signal.SIG_IGN)

    def restore(self) -> None:
        self.detach()
        previous, self._previous = self._previous, None
        if previous is None:
            return
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class Daemon:
    def __init__(self, cfg: AlphaNConfig, report_path: str | Path | None = None,
                 context: MissionContext | None = None,
                 devices_factory: Callable[..., Devices] = build_devices,
                 signals: StopSignals | None = None, journal: Journal | None = None,
                 control: ControlSocket | None = None):
        self.cfg = cfg
        self.report_path = report_path
        #: the mission journal (opened by `alpha-n run`); the daemon closes it. None: none
        #: (the tests' and the experiments' in-process daemons)
        self.journal = journal
        #: the control API's bound socket (bound by `alpha-n run` when `[runtime]
        #: control_api` is on); the daemon serves it and removes it. With it the daemon
        #: stays up when its queue is empty. None: no API
        self.control = control
        self.context = context or MissionContext()
        self.devices_factory = devices_factory
        self.notifier = SystemdNotifier()
        self.bus = Bus()
        self.map = FloorMap.from_config(cfg.map)
        self.devices: Devices | None = None
        self.executor: PathExecutor | None = None
        self.speed_loop: SpeedLoop | None = None
        self.rfid_poller: RfidPoller | None = None
        #: given by `alpha-n run` (installed before its start-up work); else our own
        self.signals = signals
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._fault = False  # a task failed, a motor stop failed, the final report or
        #                      journal records were lost
        self._missions_failed = False
        self._tasks_started = False  # an error before this is a start-up failure
        #: the pose checkpoints, with a journal (runtime/resume.py)
        self._checkpointer: Checkpointer | None = None
        self.exit_code = exit_codes.OK

    # ------------------------------------------------------------------ control

    def request_stop(self, reason: str) -> None:
        self.emergency_stop(reason)
        if not self._stop.is_set():
            self._stop_reason = reason
            self._stop.set()

    def emergency_stop(self, reason: str) -> bool:
        """Motors to zero now: the first thing done on any stop or fault. A stop that fails
        is logged as what it is and is a fault (exit 1); returns whether it worked."""
        if self.devices is None:
            return True  # nothing built, nothing can move
        try:
            self.devices.motors.stop()
        except Exception as exc:  # noqa: BLE001 - stopping must never raise past here
            self._fault = True
            log.error("motor_stop_failed", reason=reason, error=f"{type(exc).__name__}: {exc}")
            return False
        log.warning("motors_stopped", reason=reason)
        return True

    def _final_exit_code(self) -> int:
        if self._fault:
            return exit_codes.FAULT
        if self._stop_reason == MISSIONS_DONE and self._missions_failed:
            return exit_codes.MISSION_FAILED
        return exit_codes.OK  # every mission completed, or a stop was asked for

    # ------------------------------------------------------------------ run

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        own_signals = self.signals is None
        signals = self.signals = self.signals or StopSignals()
        signals.install()  # from here a signal is recorded, never fatal
        stopping_pushed = False
        try:
            async with contextlib.AsyncExitStack() as stack:
                if self.journal is not None:  # closed last, after every device
                    stack.callback(self._close_journal, self.journal)
                    self.journal.run_extra(self._report_extra())  # the map, from the start
                if self.control is not None:  # (its task removes it first; this if none ran)
                    stack.callback(self.control.close)
                devices = None
                if not signals.received:  # else: during `alpha-n run`'s start-up, build nothing
                    # A signal while the drivers are built is recorded and acted on below:
                    # an exception half-way through building could leave a port or pin held.
                    devices = self._open_devices(stack, loop)
                # Pushed after every device, so on any way out it runs before they close.
                stack.push_async_exit(self._stopping)
                stopping_pushed = True
                signals.attach(loop, self.request_stop)
                if signals.received:
                    self.request_stop(f"signal {signals.received[0]} during start-up")
                if devices is None:
                    log.info("daemon_stopping", reason=self._stop_reason)
                else:
                    await self._run_tasks(devices, loop)
        finally:
            if stopping_pushed:  # (a factory that failed is a setup error, not a stop)
                if self.speed_loop is not None:
                    log.info("speed_loop_timing", **self.speed_loop.stats.summary_ms())
                self.exit_code = self._final_exit_code()
                log.info("daemon_stopped", exit_code=self.exit_code)
            signals.detach()  # a late signal is only recorded: the exit status stands
            if own_signals:
                signals.restore()
        return self.exit_code

    def _open_devices(self, stack: contextlib.AsyncExitStack,
                      loop: asyncio.AbstractEventLoop) -> Devices:
        """Build the devices and put each on `stack` at once (no await in between, so no
        cancellation can come between the two), in the order they were opened."""
        try:
            devices = self.devices_factory(self.cfg, self.map, loop)
        except Exception as exc:
            log.error("daemon_start_failed", stage="devices", error=_describe(exc))
            raise
        self.devices = devices
        workers: set[int] = set()
        for name, device, worker in devices.opened():
            if id(worker) not in workers:  # a shared worker: shut after its last device
                workers.add(id(worker))
                stack.callback(worker.shutdown)  # after its device is closed (LIFO)
            close = getattr(device, "close", None)  # the detector may have none
            if callable(close):
                stack.push_async_callback(self._close_device, name, close, worker)
        return devices

    async def _run_tasks(self, devices: Devices, loop: asyncio.AbstractEventLoop) -> None:
        try:
            tasks = self._tasks(devices, loop)
            if self._stop.is_set():  # asked to stop before any task ran
                raise _StopRequested()
            self._tasks_started = True
            async with asyncio.TaskGroup() as group:
                for name, work, forever in tasks:
                    group.create_task(self._guard(name, work, forever), name=name)
                group.create_task(self._wait_for_stop(), name="stopper")
                self.notifier.ready()
                log.info("daemon_started", backend=self.cfg.runtime.backend,
                         tasks=[t[0] for t in tasks], missions=len(self.cfg.missions),
                         control_socket=None if self.control is None
                         else str(self.control.path))
        except* _StopRequested:
            log.info("daemon_stopping", reason=self._stop_reason)
        except* TaskFailed as group:
            for failure in group.exceptions:
                assert isinstance(failure, TaskFailed)  # (except* keeps no nested groups)
                log.error("task_failed", task=failure.name, error=str(failure.error))
            self._fault = True

    def _tasks(self, devices: Devices, loop: asyncio.AbstractEventLoop
               ) -> list[tuple[str, Callable[[], Awaitable[object]], bool]]:
        cfg = self.cfg
        # The pose the devices were built for (the simulated world stands there); a
        # factory that did not record one gets it computed here, once.
        begin = devices.start if devices.start is not None else start_pose(cfg, self.map)
        start = Pose(begin.x, begin.y, begin.heading_rad, loop.time())
        localization = cfg.localization
        resumed = self._carry_on(devices, begin.heading_rad)  # after a crash: where it is
        if resumed is not None:
            start = Pose(resumed.x, resumed.y, resumed.theta, loop.time())
            localization = localization.model_copy(update={
                "initial_position_sigma_m": resumed.sigma_m,
                "initial_heading_sigma_deg": resumed.sigma_heading_deg})
        self.speed_loop = SpeedLoop(devices.motors, devices.motor_worker, cfg.motors, self.bus,
                                    cfg.runtime.loop_lag_warn_ms / 1e3)
        localizer = Localizer(self.bus, self.map, start,
                              metres_per_count(cfg, devices.motors.counts_per_wheel_rev),
                              cfg.robot.track_width_m, cfg.rfid, localization,
                              GyroModel.from_config(cfg.imu) if devices.gyro is not None
                              else None, 1.0 / cfg.imu.rate_hz)
        if resumed is not None and resumed.calibration is not None:
            terms = restore_calibration(localizer, resumed.calibration)
            log.info("calibration_restored", terms=terms,
                     detail="what the pose filter had learned before the restart")
        self.rfid_poller = RfidPoller(devices.rfid, devices.rfid_worker, cfg.rfid, self.bus)
        camera = CameraTask(devices.camera, devices.camera_worker, devices.detector,
                            devices.detector_worker, self.bus,
                            cfg.simulation.camera_period_s if cfg.runtime.backend == "sim"
                            else cfg.camera.period_s,
                            corridor_half_width_m=cfg.robot.radius_m + 0.05,
                            stop_distance_m=cfg.robot.stop_distance_m,
                            backoff_initial_s=cfg.camera.reconnect_initial_s,
                            backoff_max_s=cfg.camera.reconnect_max_s,
                            free_space=devices.free_space)
        observer = None
        if devices.world is not None:
            from alpha_n_daemon.drivers.sim.observer import SimMissionObserver

            observer = SimMissionObserver(devices.world, self.bus.pose)
        if self.journal is not None:  # the pose checkpoints a restart starts from
            self._checkpointer = Checkpointer(self.journal.path.parent, self.journal.run_id,
                                              devices.world, localizer, self.journal)
        self.executor = PathExecutor(cfg, self.map, self.bus, self.context, observer,
                                     self.journal, stays_up=self.control is not None,
                                     on_finished=self._mission_finished,
                                     checkpoint=self._checkpointer)
        gyro_tasks: list[tuple[str, Callable[[], Awaitable[object]], bool]] = []
        if devices.gyro is not None and devices.gyro_worker is not None:
            integrator = GyroIntegrator(devices.gyro, devices.gyro_worker, cfg.imu.rate_hz,
                                        self.bus)
            gyro_tasks.append(("imu", integrator.run, True))
        api_tasks: list[tuple[str, Callable[[], Awaitable[object]], bool]] = []
        if self.control is not None:
            from alpha_n_daemon.api.server import ControlServer, DaemonParts

            server = ControlServer(self.control, DaemonParts(
                cfg, self.bus, self.executor, self.emergency_stop, self.speed_loop, camera,
                virtual_time=getattr(loop, "virtual_time", False)))
            api_tasks.append(("control_api", server.run, True))
        return gyro_tasks + [
            ("motor", self.speed_loop.run, True),
            ("localization", localizer.run, True),
            ("rfid", self.rfid_poller.run, True),
            ("camera", camera.run, True),
            ("executor", self._run_missions, False),
            ("housekeeping", self._housekeeping, True),
        ] + api_tasks

    def _carry_on(self, devices: Devices, default_theta: float) -> Estimate | None:
        """A run that carries on a crashed one (the journal's start queue says so;
        runtime/resume.py): in simulation the world is put where the killed daemon's robot
        stood; the localizer starts from the robot's last checkpoint, or what the journal
        knows, with its uncertainty (resume.Estimate). None: an ordinary start."""
        start = self.journal.start if self.journal is not None else None
        if start is None or start.continues_run is None:
            return None
        assert self.journal is not None
        state_dir = self.journal.path.parent
        if devices.world is not None:
            placed = restore_world(devices.world, state_dir)
            if placed is not None:
                log.info("sim_world_restored", x=round(placed[0], 3), y=round(placed[1], 3),
                         theta=round(placed[2], 3), detail="where the killed run left it")
        estimate = start_estimate(start, self.map, self.cfg.localization.search_sigmas,
                                  default_theta)
        if estimate is not None:
            log.warning("start_pose_from_restart", x=round(estimate.x, 3),
                        y=round(estimate.y, 3), theta=round(estimate.theta, 3),
                        sigma_m=round(estimate.sigma_m, 3),
                        sigma_heading_deg=round(estimate.sigma_heading_deg, 1),
                        source=estimate.source, continues_run=start.continues_run)
        return estimate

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
        results = await self.executor.run()  # with the control API: runs until stopped
        self._missions_failed = any(r.status != "completed" for r in results)
        if self.cfg.runtime.exits_when_done:
            self.request_stop(MISSIONS_DONE)
            return
        # Staying up until stopped. In virtual time the clock would now race through idle
        # periods of the speed loop and the pollers (a whole core busy doing nothing): from
        # here the virtual clock keeps real-time pace (runtime/virtual_time.py).
        pace = getattr(asyncio.get_running_loop(), "pace_real_time", None)
        if pace is not None:
            pace()
        log.info("missions_done", detail="staying up until stopped",
                 failed=sum(r.status != "completed" for r in results),
                 virtual_time_paced=pace is not None)
        await asyncio.Event().wait()

    def _mission_finished(self, _entry: object) -> None:
        self._write_report(final=False)  # the report is up to date after each mission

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

    async def _stopping(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, _tb: TracebackType | None) -> bool:
        """The first step out, before any device closes: motors to zero, final report."""
        if exc is not None:
            self.emergency_stop("unhandled error")
            self._fault = True
            log.error("daemon_start_failed" if not self._tasks_started else "daemon_failed",
                      error=_describe(exc))
        self.notifier.stopping()
        self.emergency_stop("shutdown")
        self._write_report(final=True)
        if self._checkpointer is not None:
            self._checkpointer.close()
        return False  # never swallows the error

    async def _close_device(self, name: str, close: Callable[[], object],
                            worker: DeviceWorker) -> None:
        """Close one device through its worker, within the stage's time limit. Logs and
        returns on failure: the devices opened before it must still be closed."""
        timeout = self.cfg.runtime.shutdown_stage_timeout_s
        try:
            await asyncio.wait_for(worker.call(close), timeout)
        except TimeoutError:
            log.error("driver_close_timeout", driver=name, timeout_s=timeout)
        except Exception as exc:  # noqa: BLE001 - keep closing the others
            log.error("driver_close_failed", driver=name, error=str(exc))
        else:
            log.info("driver_closed", driver=name)

    def _close_journal(self, journal: Journal) -> None:
        """The last step out: the exit status, then flush and close (blocking the loop, up
        to the stage's time limit: nothing else runs by now). Records it could not write
        are a fault, as a lost report is."""
        journal.run_exit(self._final_exit_code())
        if not journal.close(self.cfg.runtime.shutdown_stage_timeout_s):
            self._fault = True

    def _write_report(self, final: bool) -> bool:
        """Write the report (if one was asked for). A failure is logged, never raised: the
        drivers must still be closed. Only the final write's failure is a fault (an earlier
        one is retried at shutdown). The final one's run-level figures go to the journal
        too: `alpha-n report` rebuilds the same report from it."""
        journal = self.journal if final else None
        if self.report_path is None and journal is None:
            return True
        extra = self._report_extra()
        if journal is not None:
            journal.run_finished(extra)
        if self.report_path is None:
            return True
        try:
            write_report(self.report_path, self.executor.results if self.executor else [],
                         extra)
        except Exception as exc:  # noqa: BLE001 - the drivers must still be closed
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            log.error("report_write_failed", path=str(self.report_path), final=final,
                      error=f"{type(exc).__name__}: {reason}")
            if final:
                self._fault = True
            return False
        return True

    def _report_extra(self) -> dict[str, Any]:
        extra: dict[str, Any] = {}
        floor = embedded_map(self.cfg.map)  # `alpha-n plot-run` draws the run on it
        if floor is not None:
            extra["map"] = floor
        if self.speed_loop is not None:
            extra["speed_loop_period_error"] = self.speed_loop.stats.summary_ms()
        if self.rfid_poller is not None:
            extra["rfid"] = {"polls": self.rfid_poller.polls,
                             "published": self.rfid_poller.published,
                             "errors": dict(self.rfid_poller.errors)}
        return extra


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"
