"""Harness for running the daemon's real SpeedLoop task on the motor fakes in real time.

Used by tests/test_speed_loop_hw.py. Pieces:

- `gpio_fake` / `serial_fake`: the real driver on a fake (RPi.GPIO fake + MotorRig, or the
  pty motor board), as a `Wheels` with what a test judges (true speed, applied duty, load);
- `LoopRun`: the SpeedLoop task on a ThreadWorker (as on the robot), a commander publishing a
  fresh WheelCommand every 50 ms, and a recorder of every WheelState plus the true speed;
- `settle_time` / `worst_block`: figures on block averages (robust to one late period);
- `SchedulingProbe` / `on_fresh_fakes` / `rerun_if_starved`: a real-time scenario that fails
  while the host starved this process's threads (measured) is run once more on fresh fakes;
- `TruthSampler`: the fake's true speed sampled on its own thread (for the CLI runs).

Edge pumping (GPIO): the rig's thread integrates the motors and drives the encoder edges, and
on a loaded test machine it can be descheduled for tens of ms, so edges due by a read would
arrive late in a burst -- a callback delay a Pi's RPi.GPIO thread does not show at these edge
rates (a few hundred per second). `pump_edges` therefore makes the real driver's
`read_encoders` first deliver the edges due by now (`MotorRig.catch_up`, the same catch-up the
fake already does before every output change). Nothing else is replaced.
"""

from __future__ import annotations

import asyncio
import contextlib
import statistics
import threading
import time
import warnings
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from typing import Any, Self

import pytest

from alpha_n_daemon.drivers.base import DriverError, EncoderReading, MotorDriver
from alpha_n_daemon.drivers.gpio_motors import GpioMotorDriver
from alpha_n_daemon.drivers.serial_motors import SerialMotorDriver
from alpha_n_daemon.messages import WheelCommand
from alpha_n_daemon.motors.config import MotorsConfig
from alpha_n_daemon.runtime.bus import Bus
from alpha_n_daemon.runtime.workers import ThreadWorker
from alpha_n_daemon.tasks.motor import SpeedLoop
from tests.fakes.fake_rpi_gpio import FakeGPIO, MotorRig
from tests.fakes.serial_board import SimulatedMotorBoard
from tests.motor_loop import Tick

TARGET_RPM = 200.0
COMMAND_PERIOD_S = 0.05  # the executor's control period (runtime.control_period_s)
LAG_WARN_S = 0.1  # the loop's lag warning: above this machine's usual jitter, keeps logs short
BAND = 0.05  # "within 5 %"
BLOCK_S = 0.1  # block length for the settle time
HOLD_BLOCK_S = 0.2  # hold_report's blocks (tests/motor_loop.py)
# pyserial 3.5's write() raises "Write timeout" after a *complete* os.write when its thread was
# descheduled past write_timeout (it checks the clock after writing); this shared test machine
# deschedules threads for 100-170 ms at times, so the default 0.1 s would fail a test now and
# then for a frame that did go out. Every other link setting keeps its default.
SERIAL_TEST_LINK = {"write_timeout_s": 0.5}
# A thread of this process woke this late: the host, not the code, decided the run (a Pi
# running the daemon shows a few ms). See on_fresh_fakes.
STARVED_S = 0.03


# =========================================================================== the wheels


@dataclass
class Wheels:
    """One motor fake behind its real driver, with what a test needs to judge it."""

    name: str
    driver: MotorDriver
    cfg: MotorsConfig
    fake: Any  # the MotorRig or the SimulatedMotorBoard
    true_rpm: Callable[[int], float]
    set_load: Callable[[int, float], None]  # wheel index, N m
    applied: Callable[[int], float]  # the signed duty the hardware applies now
    theta: Callable[[int], float]  # the model's shaft angle, rad
    diagnostics: Callable[[], str]

    def stopped(self) -> bool:
        return self.applied(0) == 0.0 and self.applied(1) == 0.0


_REAL_READ_ENCODERS = GpioMotorDriver.read_encoders


def pump_edges(monkeypatch: pytest.MonkeyPatch, rig: MotorRig) -> None:
    """Make GpioMotorDriver.read_encoders deliver the encoder edges due by now first.

    Patched on the class so it also reaches a driver built inside `alpha-n motors spin`.
    See the module docstring for why; the real read runs unchanged after the catch-up.
    """

    def read_encoders(self: GpioMotorDriver) -> EncoderReading:
        rig.catch_up()
        return _REAL_READ_ENCODERS(self)

    monkeypatch.setattr(GpioMotorDriver, "read_encoders", read_encoders)


def rig_applied(rig: MotorRig, index: int) -> float:
    mode, duty = rig.bridge(rig.wheels[index])
    return duty if mode == "drive" else (float("nan") if mode == "brake" else 0.0)


@contextlib.contextmanager
def gpio_fake(monkeypatch: pytest.MonkeyPatch) -> Iterator[Wheels]:
    """The real GpioMotorDriver on the RPi.GPIO fake, its MotorRig running in real time."""
    gpio = FakeGPIO()
    cfg = MotorsConfig(driver="gpio")
    rig = MotorRig.from_config(gpio, cfg)  # sensors are powered before the driver starts
    pump_edges(monkeypatch, rig)
    driver = GpioMotorDriver.from_config(cfg, gpio)

    def set_load(index: int, torque: float) -> None:
        rig.wheels[index].motor.load_torque = torque

    with rig:
        try:
            yield Wheels(
                "gpio", driver, cfg, rig, rig.true_rpm, set_load,
                lambda i: rig_applied(rig, i), lambda i: rig.wheels[i].motor.theta,
                lambda: f"rig max gap {rig.max_gap_s:.3f} s",
            )
        finally:
            driver.close()


@contextlib.contextmanager
def serial_fake(**serial: object) -> Iterator[Wheels]:
    """The real SerialMotorDriver on a simulated board behind a pty; `serial` overrides
    `[motors.serial]` settings."""
    with SimulatedMotorBoard(seed=1) as board:
        cfg = MotorsConfig(driver="serial",
                           serial={"port": board.port_path, **SERIAL_TEST_LINK, **serial})
        driver = SerialMotorDriver.from_config(cfg)

        def set_load(index: int, torque: float) -> None:
            board.wheels[index].motor.load_torque = torque

        try:
            yield Wheels(
                "serial", driver, cfg, board, board.true_rpm, set_load, board.duty,
                lambda i: board.wheels[i].motor.theta,
                lambda: f"link {driver.stats}, board flags {board.flags:#x}",
            )
        finally:
            driver.close()


def make_fake(name: str,
              monkeypatch: pytest.MonkeyPatch) -> contextlib.AbstractContextManager[Wheels]:
    return gpio_fake(monkeypatch) if name == "gpio" else serial_fake()


# =========================================================================== the host


class SchedulingProbe:
    """A thread that asks to wake every 5 ms and keeps how late it woke: the delay the host
    (OS and GIL) gives this process's threads -- the delay a worker thread meets too."""

    def __init__(self) -> None:
        self.worst_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scheduling-probe", daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while True:
            asked = time.monotonic() + 0.005
            if self._stop.wait(0.005):
                return
            self.worst_s = max(self.worst_s, time.monotonic() - asked)


class StarvedRerun(UserWarning):
    """A real-time test was run a second time: the first attempt failed on a starved host."""


def judge_attempt(attempt: int, probe: SchedulingProbe, error: AssertionError, note: str) -> str:
    """After a failed attempt: raise (first attempt on an unstarved host, or the second
    attempt), else return the note that explains the rerun (also issued as a warning, so a
    rerun shows in pytest's summary even when the second attempt passes)."""
    if attempt == 1 and probe.worst_s > STARVED_S:
        note = (f"first attempt failed while the host starved this process (a thread woke "
                f"{probe.worst_s * 1e3:.0f} ms late, over {STARVED_S * 1e3:.0f} ms): "
                f"{str(error)[:600]}")
        warnings.warn(note, StarvedRerun, stacklevel=2)
        return note
    if note:
        raise AssertionError(f"{error}\n{note}") from error
    raise error


async def on_fresh_fakes(fake: str, monkeypatch: pytest.MonkeyPatch,
                         scenario: Callable[[Wheels], Awaitable[None]]) -> None:
    """Run a real-time `scenario` (it asserts) on fresh fakes. A failure while the host
    starved the process's threads beyond STARVED_S (what the code cannot help) earns one
    rerun on fresh fakes; a failure on an unstarved host, or a second one, fails."""
    note = ""
    for attempt in (1, 2):
        with make_fake(fake, monkeypatch) as wheels, SchedulingProbe() as probe:
            try:
                await scenario(wheels)
                return
            except AssertionError as exc:
                note = judge_attempt(attempt, probe, exc, note)


def rerun_if_starved(attempt_once: Callable[[], None]) -> None:
    """on_fresh_fakes for a synchronous attempt that builds its own fakes."""
    note = ""
    for attempt in (1, 2):
        with SchedulingProbe() as probe:
            try:
                attempt_once()
                return
            except AssertionError as exc:
                note = judge_attempt(attempt, probe, exc, note)


# =========================================================================== the task


class LoopRun:
    """One SpeedLoop task as the daemon runs it, plus a commander and a recorder.

    `async with LoopRun(wheels) as run:` starts the task (on a ThreadWorker) and the
    commander (a fresh WheelCommand every 50 ms); `await run.record(until_s)` appends a Tick
    per published WheelState, with the fake's true speed read as it arrives. Leaving the
    block cancels the task (its `finally` stops the motors) and shuts the worker down.
    """

    def __init__(self, wheels: Wheels, driver: MotorDriver | None = None) -> None:
        self.wheels = wheels
        self.bus = Bus()
        self.worker = ThreadWorker("motors")
        self.speed_loop = SpeedLoop(driver or wheels.driver, self.worker, wheels.cfg, self.bus,
                                    LAG_WARN_S)
        self.period_s = self.speed_loop.period_s
        self.trace: list[Tick] = []
        self.last_command: WheelCommand | None = None
        self.start = 0.0
        self.task: asyncio.Task[None] | None = None
        self._commander: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Self:
        self.start = asyncio.get_running_loop().time()
        self.task = asyncio.create_task(self.speed_loop.run(), name="motor")
        self.resume_commands()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.stop_commands()
        assert self.task is not None
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError, DriverError):
            await self.task
        self.worker.shutdown()

    # ------------------------------------------------------------------ commands
    def resume_commands(self, rpm: float = TARGET_RPM) -> None:
        self.stop_commands()
        self._commander = asyncio.create_task(self._command(rpm), name="commander")

    def stop_commands(self) -> None:
        if self._commander is not None:
            self._commander.cancel()
            self._commander = None

    async def _command(self, rpm: float) -> None:
        loop = asyncio.get_running_loop()
        while True:
            self.last_command = WheelCommand(rpm, rpm, loop.time())
            self.bus.wheel_commands.publish(self.last_command)
            await asyncio.sleep(COMMAND_PERIOD_S)

    # ------------------------------------------------------------------ observing
    def now(self) -> float:
        """Seconds since the task started, on the loop's clock."""
        return asyncio.get_running_loop().time() - self.start

    async def record(self, until_s: float, on_tick: Callable[[float], None] | None = None) -> None:
        """Record wheel states until `until_s` (task time) or until the task ends."""
        assert self.task is not None
        states = self.bus.wheel_states
        version = states.version
        while not self.task.done() and self.now() < until_s:
            wait = asyncio.ensure_future(states.next_after(version))
            await asyncio.wait({wait, self.task}, timeout=max(0.0, until_s - self.now()),
                               return_when=asyncio.FIRST_COMPLETED)
            if not wait.done():
                wait.cancel()
                continue
            state, version = wait.result()
            t = state.t - self.start
            self.trace.append(Tick(
                t, (state.left_rpm, state.right_rpm), (state.left_duty, state.right_duty),
                (self.wheels.true_rpm(0), self.wheels.true_rpm(1)), (False, False)))
            if on_tick is not None:
                on_tick(t)

    async def ended(self, within_s: float) -> BaseException | None:
        """Wait up to `within_s` for the task to end by itself; its exception (None: still
        running, which the caller asserts against)."""
        assert self.task is not None
        done, _ = await asyncio.wait({self.task}, timeout=within_s)
        if not done:
            return None
        return self.task.exception()

    def summary(self) -> str:
        return (f"{self.wheels.name}: loop lateness {self.speed_loop.stats.summary_ms()}, "
                f"{self.wheels.diagnostics()}")


# =========================================================================== figures


def block_means(trace: list[Tick], start: float, end: float, block: float,
                value: Callable[[Tick], tuple[float, float]]) -> dict[tuple[int, int], float]:
    """(wheel, block index) -> mean of `value` over the ticks in [start, end)."""
    blocks: dict[tuple[int, int], list[float]] = {}
    for tick in trace:
        if start <= tick.t < end:
            for wheel, v in enumerate(value(tick)):
                blocks.setdefault((wheel, int((tick.t - start) / block)), []).append(v)
    return {key: statistics.fmean(vs) for key, vs in blocks.items()}


def settle_time(trace: list[Tick], target: float, until: float) -> float | None:
    """The start of the first 0.1 s block from which on every block average of the true
    speed (both wheels) stays within 5 % of `target` until `until`; None if the last is out."""
    means = block_means(trace, 0.0, until, BLOCK_S, lambda tick: tick.true_rpm)
    last = max(k for _, k in means)
    out = [k for (_, k), mean in means.items() if abs(mean - target) > BAND * target]
    if not out:
        return 0.0
    return None if max(out) == last else (max(out) + 1) * BLOCK_S


def worst_block(trace: list[Tick], start: float, end: float, target: float,
                value: Callable[[Tick], tuple[float, float]]) -> float:
    means = block_means(trace, start, end, HOLD_BLOCK_S, value)
    return max(abs(mean - target) for mean in means.values())


async def async_wait_until(predicate: Callable[[], bool], timeout: float) -> bool:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.002)
    return predicate()


# =========================================================================== the CLI


class TruthSampler:
    """Samples a fake's true wheel speeds and applied duties at ~100 Hz on its own thread:
    an independent record of what the wheels did while the command under test ran."""

    def __init__(self, true_rpm: Callable[[int], float], applied: Callable[[int], float]) -> None:
        self.true_rpm = true_rpm
        self.applied = applied
        self.samples: list[tuple[float, float, float, bool]] = []  # t, left, right, driven
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-sampler", daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            driven = self.applied(0) != 0.0 or self.applied(1) != 0.0
            self.samples.append((time.monotonic(), self.true_rpm(0), self.true_rpm(1), driven))

    def driven_span(self) -> list[tuple[float, float, float, bool]]:
        """The samples from the first to the last one with a wheel driven: the spin."""
        driven = [i for i, s in enumerate(self.samples) if s[3]]
        assert driven, "the wheels were never driven"
        return self.samples[driven[0]:driven[-1] + 1]
