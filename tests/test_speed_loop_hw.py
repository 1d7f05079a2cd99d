"""The daemon's real speed-loop task (tasks/motor.py `SpeedLoop`) on the faithful motor fakes.

Unlike tests/motor_loop.py (a test-only loop), these run the task the daemon runs: an asyncio
task on the default (real-time) event loop calling the real driver through a `ThreadWorker`,
fed `WheelCommand`s on a `Bus` every 50 ms as the executor does, publishing `WheelState`s
(harness: tests/speed_loop_harness.py). The wheels are the fakes' DC motor models
(tests/fakes/dc_motor.py): the GPIO one behind the pin-level RPi.GPIO fake and its `MotorRig`
thread, the serial one behind a pty board. What is judged is the model's TRUE speed (plus the
loop's own estimate), in block averages: on this shared 2-core machine a single period can
start 50-100 ms late, which a single sample shows and the distance a wheel covers does not.

Three tests pin bugs this file found in tasks/motor.py (fixed): a stop undone by an in-flight
set_outputs, a coasting wheel plugged when commands resume, counts stamped before a late
worker read them.
"""

from __future__ import annotations

import asyncio
import json
import statistics
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import structlog

from alpha_n_daemon import cli
from alpha_n_daemon.drivers import gpio_motors
from alpha_n_daemon.drivers.base import EncoderReading, MotorDriver
from alpha_n_daemon.drivers.serial_motors import MotorLinkError, SerialMotorDriver
from alpha_n_daemon.messages import Fault
from alpha_n_daemon.motors.config import MotorsConfig
from alpha_n_daemon.tasks.motor import MotorStallError
from tests.fakes.fake_rpi_gpio import FakeGPIO, MotorRig
from tests.fakes.serial_board import (
    FLAG_HOST_STOP,
    FLAG_LINK_WATCHDOG,
    SimulatedMotorBoard,
)
from tests.maps import map_toml
from tests.motor_loop import hold_report
from tests.speed_loop_harness import (
    BAND,
    SERIAL_TEST_LINK,
    TARGET_RPM,
    LoopRun,
    TruthSampler,
    Wheels,
    async_wait_until,
    gpio_fake,
    on_fresh_fakes,
    pump_edges,
    rerun_if_starved,
    rig_applied,
    serial_fake,
    settle_time,
    worst_block,
)

LOAD_TORQUE = 0.3  # N m at the wheel: about 50 RPM lost at constant duty
LOCKED_TORQUE = 5.0  # beyond the model's ~2 N m stall torque: the wheel cannot turn
# Measured on the shared 2-core machine (load ~2): settled by 0.4-0.9 s (block averages).
SETTLE_BOUND_S = 1.2
LOAD_AT_S = 1.6
HOLD_BEFORE = (SETTLE_BOUND_S, LOAD_AT_S)
HOLD_AFTER = (LOAD_AT_S + 0.6, LOAD_AT_S + 1.4)  # recovered from the load step by then
SPIN_S = 2.0  # `alpha-n motors spin --seconds`


# =========================================================================== fixtures


@pytest.fixture
def gpio_wheels(monkeypatch: pytest.MonkeyPatch) -> Iterator[Wheels]:
    with gpio_fake(monkeypatch) as wheels:
        yield wheels


@pytest.fixture
def serial_wheels() -> Iterator[Wheels]:
    with serial_fake() as wheels:
        yield wheels


@pytest.fixture
def board(serial_wheels: Wheels) -> SimulatedMotorBoard:
    return serial_wheels.fake


@pytest.fixture(params=["gpio", "serial"])
def wheels(request: pytest.FixtureRequest) -> Wheels:
    return request.getfixturevalue(f"{request.param}_wheels")


# =========================================================================== closed loop


async def settles_and_holds_through_load_step(wheels: Wheels) -> None:
    def load(t: float) -> None:
        if t >= LOAD_AT_S:
            for i in (0, 1):
                wheels.set_load(i, LOAD_TORQUE)

    async with LoopRun(wheels) as run:
        await run.record(HOLD_AFTER[1], load)
        assert not run.task.done(), run.task.exception()
    trace = run.trace
    settle = settle_time(trace, TARGET_RPM, LOAD_AT_S)
    before = hold_report(trace, *HOLD_BEFORE, TARGET_RPM)
    after = hold_report(trace, *HOLD_AFTER, TARGET_RPM)
    estimate_worst = [worst_block(trace, *window, TARGET_RPM, lambda tick: tick.measured)
                      for window in (HOLD_BEFORE, HOLD_AFTER)]
    info = (f"settle {settle} s; before load {before}; after load {after}; worst estimate "
            f"blocks {estimate_worst}; {run.summary()}")
    print(f"FIGURES {wheels.name}: {info}")  # for `pytest -s`

    assert settle is not None and settle <= SETTLE_BOUND_S, info
    for report, (start, end) in ((before, HOLD_BEFORE), (after, HOLD_AFTER)):
        nominal = 2 * (end - start) / run.period_s  # both wheels, every period
        assert report["samples"] >= 0.7 * nominal, info  # the loop really ran at ~50 Hz
        assert report["mean"] == pytest.approx(TARGET_RPM, rel=0.02), info
        assert report["worst_block"] <= BAND * TARGET_RPM, info
        assert report["estimate_mean"] == pytest.approx(TARGET_RPM, rel=BAND), info
    # (The estimate's own block averages are only reported: a worker thread scheduled late
    # spikes single estimates, see test_a_late_worker_thread_does_not_distort_the_speed_estimate.)
    # the load was really felt (the wheel slowed) and carried by a higher duty
    dip = min(statistics.fmean(tick.true_rpm) for tick in trace
              if LOAD_AT_S <= tick.t < HOLD_AFTER[0])
    assert dip < TARGET_RPM * (1 - BAND), info
    duty_before, duty_after = (
        statistics.fmean(tick.duty[0] for tick in trace if start <= tick.t < end)
        for start, end in (HOLD_BEFORE, HOLD_AFTER))
    assert duty_after - duty_before > 0.1, info


@pytest.mark.parametrize("fake", ["gpio", "serial"])
async def test_speed_loop_settles_and_holds_200_rpm_through_load_step(
    fake: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    await on_fresh_fakes(fake, monkeypatch, settles_and_holds_through_load_step)


# =========================================================================== faults


async def test_locked_wheel_is_a_stall_fault_and_stops_the_motors(wheels: Wheels) -> None:
    wheels.set_load(0, LOCKED_TORQUE)  # the left wheel is blocked
    sl_cfg = wheels.cfg.speed_loop
    async with LoopRun(wheels) as run:
        await run.record(2.0)
        error = await run.ended(0.1)
        faults = run.bus.faults.drain()
        info = f"{error!r}; faults {faults}; {run.summary()}"
        assert isinstance(error, MotorStallError), info
        assert "left wheel stalled" in str(error), info
        # stopped by the loop itself, before anyone else closes the driver
        assert await async_wait_until(wheels.stopped, 0.2), info
    assert len(faults) == 1, info
    assert faults[0] == Fault("motor", str(error), faults[0].t), info
    driven = next(tick for tick in run.trace if abs(tick.duty[0]) >= sl_cfg.stall_min_duty)
    waited = faults[0].t - run.start - driven.t
    # not before the timeout (the wheel got its full chance), and not long after it
    assert sl_cfg.stall_timeout_s <= waited <= sl_cfg.stall_timeout_s + 0.25, info
    assert wheels.theta(0) == 0.0, info  # the locked wheel never moved
    assert run.trace[-1].true_rpm[1] > 0.5 * TARGET_RPM, info  # the free one was turning
    assert wheels.stopped(), info
    if wheels.name == "serial":  # stopped by the host's STOP, not by the board's watchdog
        board: SimulatedMotorBoard = wheels.fake
        assert board.flags & FLAG_HOST_STOP and board.watchdog_trips == 0, info


async def test_dead_link_ends_the_task_and_the_board_stops_itself(
    board: SimulatedMotorBoard, serial_wheels: Wheels
) -> None:
    async with LoopRun(serial_wheels) as run:
        await run.record(0.6)
        assert board.duty(0) > 0.3
        board.go_silent()  # cable cut: nothing gets through either way
        cut = run.now()
        error = await run.ended(1.5)
        ended = run.now() - cut
        info = f"{error!r} after {ended:.3f} s; {run.summary()}"
        assert isinstance(error, MotorLinkError), info
        assert "no valid telemetry" in str(error), info
        link_timeout = serial_wheels.cfg.serial.link_timeout_s
        # the last telemetry came up to one board period before the cut
        earliest = link_timeout - board.telemetry_period_s - 0.005
        assert earliest <= ended <= link_timeout + 2 * run.period_s + 0.15, info
        # The task's STOP is lost on the dead link: the board's own watchdog stops the wheels.
        assert await async_wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0,
                                      board.link_timeout_s + 0.2), info
    assert board.watchdog_trips == 1 and board.flags & FLAG_LINK_WATCHDOG, info
    assert not board.flags & FLAG_HOST_STOP, info
    assert run.bus.faults.drain() == []  # a link error ends the task; the supervisor reports it


async def test_garbled_frames_below_the_limit_are_survived(
    board: SimulatedMotorBoard, serial_wheels: Wheels
) -> None:
    driver = serial_wheels.driver
    assert isinstance(driver, SerialMotorDriver)
    max_bad = serial_wheels.cfg.serial.max_bad_frames
    async with LoopRun(serial_wheels) as run:
        await run.record(1.0)  # settled (see SETTLE_BOUND_S)
        before = driver.stats
        for burst_at in (1.0, 1.2, 1.4):  # garbage, and bad CRCs short of max_bad_frames
            await run.record(burst_at)
            board.send_garbage(300)
            board.corrupt_telemetry(max_bad // 3)
        await run.record(1.8)
        after = driver.stats
        info = f"before {before}; after {after}; {run.summary()}"
        assert not run.task.done(), f"{run.task.exception()!r}; {info}"
    assert after.bad_crc - before.bad_crc >= 3 * (max_bad // 3), info
    assert after.skipped_bytes > before.skipped_bytes, info
    assert after.consecutive_bad == 0, info  # resynchronised: good frames since
    nominal = (1.8 - 1.0) / board.telemetry_period_s
    assert after.telemetry - before.telemetry >= 0.5 * nominal, info  # telemetry went on
    report = hold_report(run.trace, 1.0, 1.8, TARGET_RPM)
    assert report["mean"] == pytest.approx(TARGET_RPM, rel=0.02), f"{report}; {info}"
    assert report["worst_block"] <= BAND * TARGET_RPM, f"{report}; {info}"


async def test_too_many_bad_frames_in_a_row_is_a_link_fault() -> None:
    # A long link timeout: a host stall (the reader thread descheduled for longer than the
    # 0.2 s default, seen on a loaded CI machine) must not end the run by the other rule.
    with serial_fake(link_timeout_s=2.0) as serial_wheels:
        await _bad_frames_end_the_run(serial_wheels, serial_wheels.fake)


async def _bad_frames_end_the_run(serial_wheels: Wheels, board: SimulatedMotorBoard) -> None:
    async with LoopRun(serial_wheels) as run:
        await run.record(0.6)
        board.corrupt_telemetry(10_000)  # every frame from now on has a bad CRC
        start = run.now()
        error = await run.ended(1.0)
        ended = run.now() - start
        info = f"{error!r} after {ended:.3f} s; {run.summary()}"
        assert isinstance(error, MotorLinkError), info
        assert "corrupt frames in a row" in str(error), info
        # max_bad_frames telemetry periods of the board (100 Hz), plus scheduling
        limit = serial_wheels.cfg.serial.max_bad_frames * board.telemetry_period_s
        worst_late = run.speed_loop.stats.summary_ms()["max_ms"] / 1e3
        assert ended <= limit + 2 * run.period_s + 0.15 + worst_late, info
        # the host's STOP does get through (only the telemetry is garbled)
        assert await async_wait_until(lambda: board.duty(0) == 0.0 and board.duty(1) == 0.0,
                                      0.2), info
    assert board.flags & FLAG_HOST_STOP and board.watchdog_trips == 0, info


async def test_missing_commands_turn_the_outputs_off_but_the_task_runs_on(wheels: Wheels) -> None:
    timeout = wheels.cfg.speed_loop.command_timeout_s
    async with LoopRun(wheels) as run:
        await run.record(0.6)
        run.stop_commands()
        assert run.last_command is not None
        deadline = run.last_command.issued_at - run.start + timeout
        await run.record(deadline + 0.35)
        info = f"deadline {deadline:.3f} s; {run.summary()}"
        assert not run.task.done(), f"{run.task.exception()!r}; {info}"
        hardware_off = wheels.stopped()
        late = [tick for tick in run.trace if tick.t > deadline]
        early = [tick for tick in run.trace if tick.t <= deadline]
        assert len(late) >= 10, info  # it keeps publishing wheel states at ~50 Hz
        # The decision is exact: driven up to the deadline, zero from the first period after.
        assert min(abs(d) for d in early[-1].duty) > 0.3, info
        assert all(tick.duty == (0.0, 0.0) for tick in late), info
        # ... and prompt: within two periods, allowing for what the loop measured it was late
        worst_late = run.speed_loop.stats.summary_ms()["max_ms"] / 1e3
        assert late[0].t - deadline <= 2 * run.period_s + worst_late, info
        assert hardware_off, info
        assert late[-1].true_rpm[0] < early[-1].true_rpm[0] - 20, info  # coasting down
        # commands again: the same task drives again
        run.resume_commands()
        resumed = run.now()
        await run.record(resumed + 0.2)
        assert all(abs(d) > 0 for d in run.trace[-1].duty), info
        assert not run.task.done(), info


async def test_cancelling_the_task_stops_the_motors(wheels: Wheels) -> None:
    async with LoopRun(wheels) as run:
        await run.record(0.6)
        assert min(abs(wheels.applied(i)) for i in (0, 1)) > 0.3
        run.task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await run.task
        info = run.summary()
        assert await async_wait_until(wheels.stopped, 0.1), info
        speed = wheels.true_rpm(0)
        await asyncio.sleep(0.1)
        assert wheels.stopped(), info  # and nothing drove them again
        assert 0.0 <= wheels.true_rpm(0) < speed, info  # coasting down
    if wheels.name == "serial":
        assert wheels.driver.last_telemetry is not None
        assert wheels.driver.last_telemetry.flags & FLAG_HOST_STOP, info  # the host said STOP


class SlowOutputs(MotorDriver):
    """The real driver, whose set_outputs() is held up 30 ms on the worker thread before it
    runs (a thread preempted mid-call, a serial write waiting on a full buffer): this opens
    the window in which the task can be cancelled while a set_outputs() is in flight."""

    HOLD_S = 0.03

    def __init__(self, inner: MotorDriver) -> None:
        self.inner = inner
        self.counts_per_wheel_rev = inner.counts_per_wheel_rev
        self.in_flight = threading.Event()

    def set_outputs(self, left: float, right: float) -> None:
        self.in_flight.set()
        time.sleep(self.HOLD_S)
        self.in_flight.clear()
        self.inner.set_outputs(left, right)

    def read_encoders(self) -> EncoderReading:
        return self.inner.read_encoders()

    def stop(self) -> None:
        self.inner.stop()


async def test_cancel_during_an_in_flight_set_outputs_leaves_the_motors_stopped(
    gpio_wheels: Wheels,
) -> None:
    slow = SlowOutputs(gpio_wheels.driver)
    async with LoopRun(gpio_wheels, slow) as run:
        await run.record(0.5)
        assert await async_wait_until(slow.in_flight.is_set, 0.5)
        run.task.cancel()  # while set_outputs() waits on the worker thread
        with pytest.raises(asyncio.CancelledError):
            await run.task
        await asyncio.sleep(2 * SlowOutputs.HOLD_S)
        applied = (gpio_wheels.applied(0), gpio_wheels.applied(1))
    assert applied == (0.0, 0.0), f"after the task ended the bridges still drive {applied}"


async def test_resumed_command_does_not_reverse_a_coasting_wheel(gpio_wheels: Wheels) -> None:
    timeout = gpio_wheels.cfg.speed_loop.command_timeout_s
    async with LoopRun(gpio_wheels) as run:
        await run.record(0.6)
        run.stop_commands()
        assert run.last_command is not None
        deadline = run.last_command.issued_at - run.start + timeout
        await run.record(deadline + 0.06)
        rolling = run.trace[-1].true_rpm
        run.resume_commands()  # same +200 RPM target, wheel still rolling forward
        resumed = run.now()
        await run.record(resumed + 0.3)
    info = f"rolling at {rolling} when commands resumed; {run.summary()}"
    assert min(rolling) > 0.5 * TARGET_RPM, info
    after = [tick for tick in run.trace if tick.t >= resumed]
    worst = min(min(tick.duty) for tick in after)
    assert worst >= 0.0, f"reverse duty {worst:.2f} for a forward command; {info}"


class LateRead(MotorDriver):
    """The real driver; once armed, one read_encoders() starts 50 ms late on the worker thread,
    as when that thread is scheduled late (measured on this machine: 49-61 ms at times)."""

    DELAY_S = 0.05

    def __init__(self, inner: MotorDriver) -> None:
        self.inner = inner
        self.counts_per_wheel_rev = inner.counts_per_wheel_rev
        self.armed = False
        self.delayed = False

    def set_outputs(self, left: float, right: float) -> None:
        self.inner.set_outputs(left, right)

    def read_encoders(self) -> EncoderReading:
        if self.armed:
            self.armed = False
            time.sleep(self.DELAY_S)
            self.delayed = True
        return self.inner.read_encoders()

    def stop(self) -> None:
        self.inner.stop()


async def test_a_late_worker_thread_does_not_distort_the_speed_estimate(
    gpio_wheels: Wheels,
) -> None:
    late = LateRead(gpio_wheels.driver)
    async with LoopRun(gpio_wheels, late) as run:
        await run.record(0.6)
        armed_at = run.now()
        late.armed = True
        await run.record(armed_at + 0.2)
    assert late.delayed
    window = [tick for tick in run.trace if tick.t >= armed_at - run.period_s]
    worst = max(abs(m - t) for tick in window for m, t in zip(tick.measured, tick.true_rpm))
    # 20 % of 200 RPM: well above the slot disc's one count per window (15 RPM)
    assert worst <= 0.2 * TARGET_RPM, f"estimate off by {worst:.0f} RPM; {run.summary()}"


# =========================================================================== alpha-n motors spin


@pytest.fixture
def restore_logging() -> Iterator[None]:
    # cli.main() points structlog at the (captured) stderr of the test; undo that after
    yield
    structlog.reset_defaults()


def spin(config: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    code = cli.main(["motors", "spin", "--config", str(config), "--rpm", str(TARGET_RPM),
                     "--seconds", str(SPIN_S), "--json"])
    out, err = capsys.readouterr()
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 0, f"exit {code}: {errors or err[-600:]}"
    return json.loads(out)


def check_spin_report(report: dict[str, Any], driver: str, truth: TruthSampler) -> None:
    span = truth.driven_span()
    end = span[-1][0]
    last_second = [s for s in span if s[0] >= end - 1.0]
    info = f"report {report}; true speed over the last second: " + ", ".join(
        f"{statistics.fmean(s[w] for s in last_second):.1f}" for w in (1, 2))
    assert report["driver"] == driver, info
    assert SPIN_S - 0.2 <= end - span[0][0] <= SPIN_S + 0.5, info  # it spun for --seconds
    for w, side in ((1, "left"), (2, "right")):
        f = report[side]
        assert f["target_rpm"] == TARGET_RPM, info
        assert f["final_rpm"] == pytest.approx(TARGET_RPM, rel=BAND), info
        assert abs(f["mean_error_rpm"]) <= BAND * TARGET_RPM, info
        # single estimates: a late worker thread can spike one
        assert abs(f["mean_error_rpm"]) <= f["max_error_rpm"] < 2 * TARGET_RPM, info
        # spin_figures may call the very last sample "settled": up to the end of the run
        assert f["settle_time_s"] is None or 0.2 <= f["settle_time_s"] <= SPIN_S + 0.1, info
        # the report agrees with what the wheels really did
        true_mean = statistics.fmean(s[w] for s in last_second)
        assert true_mean == pytest.approx(TARGET_RPM, rel=BAND), info
        assert TARGET_RPM + f["mean_error_rpm"] == pytest.approx(true_mean, rel=BAND), info


# The spin command judges the loop's own estimate sample by sample (final_rpm is the last one,
# settle_time_s needs every later one in the 5 % band). With the default 20-slot disc that is
# 40 counts per revolution: one count in the 0.1 s window is 15 RPM (7.5 %) at 200 RPM, so those
# single-sample figures swing past 5 % while the wheel holds 200 (measured: settle "never" in
# 2 of 5 GPIO runs, final 226 RPM). The spin tests therefore wire quadrature encoders (80
# counts per revolution, 3.75 % per count, within the GPIO edge-rate limit).
QUAD_WIRING = {"left": {"encoder_b_pin": 27}, "right": {"encoder_b_pin": 23}}
QUAD_TOML = "[motors.left]\nencoder_b_pin = 27\n[motors.right]\nencoder_b_pin = 23\n"


def write_config(tmp_path: Path, motors_toml: str) -> Path:
    path = tmp_path / "alpha-n.toml"
    path.write_text(map_toml([("A", 0, 0), ("B", 0, 2)], [("A", "B")], extra=motors_toml))
    return path


def test_motors_spin_cli_on_gpio(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str], restore_logging: None) -> None:
    config = write_config(tmp_path, '[motors]\ndriver = "gpio"\n' + QUAD_TOML)
    cfg = MotorsConfig(driver="gpio", **QUAD_WIRING)  # the wiring that config describes

    def attempt() -> None:
        gpio = FakeGPIO()
        rig = MotorRig.from_config(gpio, cfg)
        pump_edges(monkeypatch, rig)
        monkeypatch.setattr(gpio_motors, "import_rpi_gpio", lambda: gpio)  # the Pi's RPi.GPIO
        with rig, TruthSampler(rig.true_rpm, lambda i: rig_applied(rig, i)) as truth:
            report = spin(config, capsys)
            time.sleep(0.05)
        check_spin_report(report, "gpio", truth)
        assert ("setmode", (FakeGPIO.BCM,)) in gpio.calls
        edge_pins = [args[0] for name, args in gpio.calls if name == "add_event_detect"]
        assert sorted(edge_pins) == [17, 22, 23, 27]  # both channels of both encoders
        for wheel_cfg in (cfg.left, cfg.right):  # closed: coasting, our pins released
            for pin in wheel_cfg.pins().values():
                assert gpio.direction(pin) is None
        assert all(rig.bridge(w) == ("coast", 0.0) for w in rig.wheels)

    rerun_if_starved(attempt)


def test_motors_spin_cli_on_serial(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                   restore_logging: None) -> None:
    link = "".join(f"{key} = {value}\n" for key, value in SERIAL_TEST_LINK.items())

    def attempt() -> None:
        with SimulatedMotorBoard(seed=2, quadrature=True) as board:
            config = write_config(tmp_path, f'[motors]\ndriver = "serial"\n[motors.serial]\n'
                                            f'port = "{board.port_path}"\n{link}{QUAD_TOML}')
            with TruthSampler(board.true_rpm, board.duty) as truth:
                report = spin(config, capsys)
                time.sleep(0.05)
            check_spin_report(report, "serial", truth)
            assert board.duty(0) == 0.0 and board.duty(1) == 0.0
            assert board.flags & FLAG_HOST_STOP and board.watchdog_trips == 0  # closed: STOP

    rerun_if_starved(attempt)
