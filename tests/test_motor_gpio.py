"""GpioMotorDriver against the pin-level RPi.GPIO fake and its motor rig."""

from __future__ import annotations

import statistics
import sys
import threading
import time
import types

import pytest

from alpha_n_daemon.drivers.base import DeviceMissingError, DriverError
from alpha_n_daemon.drivers.encoders import QuadratureEncoder, SlotEncoder
from alpha_n_daemon.drivers.gpio_motors import GpioMotorDriver
from alpha_n_daemon.motors.config import MotorsConfig
from tests.fakes.fake_rpi_gpio import FakeGPIO, MotorRig
from tests.motor_loop import hold_report, run_speed_loop

G = FakeGPIO  # constants

SLOT = MotorsConfig(driver="gpio")
QUAD = MotorsConfig(driver="gpio", left={"encoder_b_pin": 27}, right={"encoder_b_pin": 23})


@pytest.fixture
def gpio() -> FakeGPIO:
    return FakeGPIO()


def make(gpio: FakeGPIO, cfg: MotorsConfig = SLOT) -> tuple[GpioMotorDriver, MotorRig]:
    rig = MotorRig.from_config(gpio, cfg)  # sensors are powered before the driver starts
    return GpioMotorDriver.from_config(cfg, gpio), rig


def transitions(gpio: FakeGPIO, pin: int) -> int:
    """Level changes the fake recorded on an input pin (its first entry is the initial level)."""
    return len(gpio.history.get(pin, ()))


# --------------------------------------------------------------------------- setup and pins


def test_setup_configures_pins_like_the_wiring(gpio: FakeGPIO) -> None:
    driver, _ = make(gpio, QUAD)
    assert gpio.getmode() == G.BCM
    for wheel in (QUAD.left, QUAD.right):
        for pin in (wheel.in1_pin, wheel.in2_pin, wheel.pwm_pin):
            assert gpio.direction(pin) == G.OUT and gpio.level(pin) == 0
        pwm = gpio.pwm(wheel.pwm_pin)
        assert pwm is not None and pwm.running and pwm.frequency == 1000 and pwm.duty_cycle == 0
        for pin in (wheel.encoder_a_pin, wheel.encoder_b_pin):
            assert gpio.direction(pin) == G.IN and gpio.pull(pin) == G.PUD_UP
            assert gpio.edge_detection(pin) == G.BOTH
    detects = [args for name, args in gpio.calls if name == "add_event_detect"]
    assert len(detects) == 4 and all(bouncetime is None for _, _, bouncetime in detects)
    assert driver.counts_per_wheel_rev == 80.0


def test_direction_pins_and_duty(gpio: FakeGPIO) -> None:
    driver, _ = make(gpio)
    left, right = SLOT.left, SLOT.right
    driver.set_outputs(0.5, -0.25)
    assert (gpio.level(left.in1_pin), gpio.level(left.in2_pin)) == (1, 0)
    assert (gpio.level(right.in1_pin), gpio.level(right.in2_pin)) == (0, 1)
    assert gpio.pwm(left.pwm_pin).duty_cycle == 50.0
    assert gpio.pwm(right.pwm_pin).duty_cycle == 25.0
    driver.set_outputs(-1.0, 1.0)
    assert (gpio.level(left.in1_pin), gpio.level(left.in2_pin)) == (0, 1)
    assert (gpio.level(right.in1_pin), gpio.level(right.in2_pin)) == (1, 0)
    assert gpio.pwm(left.pwm_pin).duty_cycle == 100.0
    driver.set_outputs(0.0, 0.0)
    for wheel in (left, right):
        assert (gpio.level(wheel.in1_pin), gpio.level(wheel.in2_pin)) == (0, 0)
        assert gpio.pwm(wheel.pwm_pin).duty_cycle == 0.0


def test_reversal_never_shorts_the_bridge_into_brake(gpio: FakeGPIO) -> None:
    driver, _ = make(gpio)
    for duty in (0.5, -0.5, 0.3, -0.7, 0.2):
        driver.set_outputs(duty, -duty)
    for wheel in (SLOT.left, SLOT.right):
        levels = {wheel.in1_pin: 0, wheel.in2_pin: 0}
        writes = [args for name, args in gpio.calls if name == "output" and args[0] in levels]
        assert len(writes) >= 10
        for pin, level in writes:  # replay the pin writes in the order they happened
            levels[pin] = level
            assert not (levels[wheel.in1_pin] and levels[wheel.in2_pin]), "IN1 = IN2 = high"


def test_inverted_wheel_flips_drive_and_counts(gpio: FakeGPIO) -> None:
    cfg = MotorsConfig(
        driver="gpio", left={"inverted": True, "encoder_b_pin": 27}, right={"encoder_b_pin": 23}
    )
    driver, rig = make(gpio, cfg)
    driver.set_outputs(0.6, 0.6)
    assert (gpio.level(cfg.left.in1_pin), gpio.level(cfg.left.in2_pin)) == (0, 1)
    assert (gpio.level(cfg.right.in1_pin), gpio.level(cfg.right.in2_pin)) == (1, 0)
    rig.advance(0.5)
    reading = driver.read_encoders()
    assert rig.wheels[0].motor.omega < 0 < rig.wheels[1].motor.omega  # motors turn opposite ways
    assert reading.left_counts > 0 and reading.right_counts > 0  # both wheels: robot forward
    assert abs(reading.left_counts - reading.right_counts) <= 2


def test_rejects_bad_duty(gpio: FakeGPIO) -> None:
    driver, _ = make(gpio)
    with pytest.raises(ValueError, match="left duty"):
        driver.set_outputs(1.5, 0.0)
    with pytest.raises(ValueError, match="right duty"):
        driver.set_outputs(0.0, float("nan"))


# --------------------------------------------------------------------------- counting


@pytest.mark.parametrize("duty", [0.6, -0.6])
def test_slot_counts_both_edges_in_commanded_direction(gpio: FakeGPIO, duty: float) -> None:
    driver, rig = make(gpio)
    driver.set_outputs(duty, duty)
    for _ in range(20):
        rig.advance(0.05)  # callbacks fire synchronously inside advance()
    reading = driver.read_encoders()
    pin_a = SLOT.left.encoder_a_pin
    edges = transitions(gpio, pin_a) - 1  # the first entry is the sensor's power-on level
    assert edges > 100
    assert reading.left_counts == (edges if duty > 0 else -edges)
    pulses = rig.wheels[0].pulses  # channel-A periods the wheel really turned
    assert abs(reading.left_counts - 2 * pulses) <= 1.0


def test_slot_keeps_direction_while_coasting(gpio: FakeGPIO) -> None:
    driver, rig = make(gpio)
    driver.set_outputs(-0.8, -0.8)
    rig.advance(0.5)
    before = driver.read_encoders().left_counts
    driver.set_outputs(0.0, 0.0)  # coast: the wheel rolls on backwards
    rig.advance(0.3)
    after = driver.read_encoders().left_counts
    assert after < before < 0


@pytest.mark.parametrize("duty", [0.6, -0.6])
def test_quadrature_counts_direction_from_phase(gpio: FakeGPIO, duty: float) -> None:
    driver, rig = make(gpio, QUAD)
    driver.set_outputs(duty, -duty)
    for _ in range(20):
        rig.advance(0.05)
    reading = driver.read_encoders()
    left, right = driver.encoder_snapshots()
    assert left.errors == 0 and right.errors == 0
    edges = (transitions(gpio, 17) - 1) + (transitions(gpio, 27) - 1)
    assert reading.left_counts == (edges if duty > 0 else -edges)
    assert abs(reading.left_counts - 4 * rig.wheels[0].pulses) <= 1.0
    assert abs(reading.right_counts - 4 * rig.wheels[1].pulses) <= 1.0
    assert (reading.left_counts > 0) == (duty > 0) and (reading.right_counts > 0) == (duty < 0)


def test_quadrature_table_and_lost_edges() -> None:
    levels = {"a": 0, "b": 0}
    enc = QuadratureEncoder(lambda: levels["a"], lambda: levels["b"])
    forward = [(1, 0), (1, 1), (0, 1), (0, 0)] * 3  # A leads B
    for a, b in forward:
        levels["a"], levels["b"] = a, b
        enc.on_edge(0)
    assert enc.snapshot().counts == 12
    for a, b in reversed([(0, 0)] + forward[:-1]):
        levels["a"], levels["b"] = a, b
        enc.on_edge(0)
    assert enc.snapshot().counts == 0
    levels["a"], levels["b"] = 1, 1  # from 00 straight to 11: an edge was lost
    enc.on_edge(0)
    snap = enc.snapshot()
    assert snap.counts == 0 and snap.errors == 1 and snap.edge_interval_s is None
    enc.on_edge(0)  # a callback whose edge bounced back already: no change, no count
    assert enc.snapshot().counts == 0


def test_slot_encoder_interval_uses_callback_time() -> None:
    clock = iter([0, 10_000_000, 35_000_000, 35_000_000 + 10**9])  # ns
    enc = SlotEncoder(clock_ns=lambda: next(clock))
    enc.on_edge(0)
    enc.on_edge(0)  # 10 ms later
    snap = enc.snapshot()  # read at 35 ms: last edge 25 ms ago
    assert snap.counts == 2 and snap.edge_interval_s == pytest.approx(0.010)
    assert snap.last_edge_age_s == pytest.approx(0.025)
    assert enc.snapshot().edge_interval_s is None  # 1 s later: stale


def test_edge_interval_matches_wheel_speed_in_real_time(gpio: FakeGPIO) -> None:
    driver, rig = make(gpio)
    with rig:
        driver.set_outputs(0.3, 0.3)
        time.sleep(0.6)  # settle (time constant 0.1 s)
        samples = []
        for _ in range(15):
            time.sleep(0.02)
            reading = driver.read_encoders()
            expected = 60.0 / (rig.true_rpm(0) * driver.counts_per_wheel_rev)
            samples.append(reading.left_edge_interval_s / expected)
        driver.stop()
        deadline = time.monotonic() + 2.0
        while rig.true_rpm(0) != 0.0 and time.monotonic() < deadline:
            time.sleep(0.02)  # coasting to a halt
        assert rig.true_rpm(0) == 0.0
        time.sleep(0.6)  # no edge for longer than the staleness limit (0.5 s)
        stale = driver.read_encoders()
    assert statistics.median(samples) == pytest.approx(1.0, abs=0.15), rig.max_gap_s
    assert stale.left_edge_interval_s is None


# --------------------------------------------------------------------------- closed loop


def test_closed_loop_holds_200_rpm_through_load_step(gpio: FakeGPIO) -> None:
    driver, rig = make(gpio)

    def load(t: float) -> None:
        # Deliver the edges due by now before each read: on this shared test machine the
        # rig's thread can be descheduled for ~100 ms, a callback delay a Pi does not show
        # at these edge rates, and a burst of stale-then-late counts is a disturbance of
        # the test machine, not of the loop under test.
        rig.catch_up()
        if t >= 1.5:
            for wheel in rig.wheels:
                wheel.motor.load_torque = 0.3  # ~50 RPM drop at constant duty

    with rig:
        trace = run_speed_loop(driver, SLOT, lambda t: 200.0, 3.2, rig.true_rpm, load)
        driver.stop()
    before = hold_report(trace, 0.9, 1.5, 200.0)
    after = hold_report(trace, 2.2, 3.2, 200.0)
    info = f"before {before} after {after} rig max gap {rig.max_gap_s:.3f} s"
    for report in (before, after):
        assert report["mean"] == pytest.approx(200.0, rel=0.02), info
        assert report["estimate_mean"] == pytest.approx(200.0, rel=0.05), info
        assert report["worst_block"] <= 0.05 * 200.0, info
    # the load really was felt: the duty rose to carry it
    duty_before = statistics.mean(t.duty[0] for t in trace if 0.9 <= t.t < 1.5)
    duty_after = statistics.mean(t.duty[0] for t in trace if 2.1 <= t.t < 3.2)
    assert duty_after - duty_before > 0.1, info


def test_blocked_wheel_trips_stall_detector(gpio: FakeGPIO) -> None:
    driver, rig = make(gpio)
    rig.wheels[0].motor.load_torque = 5.0  # beyond the motor's ~2 N m stall torque
    with rig:
        trace = run_speed_loop(driver, SLOT, lambda t: 200.0, 1.4, rig.true_rpm)
        driver.stop()
    assert trace[-1].stalled == (True, False)
    first = next(t for t in trace if t.stalled[0])
    driven_from = next(t for t in trace if abs(t.duty[0]) >= SLOT.speed_loop.stall_min_duty)
    assert first.t - driven_from.t >= SLOT.speed_loop.stall_timeout_s - 0.03
    assert rig.wheels[0].motor.theta == 0.0


# --------------------------------------------------------------------------- stop / close


def test_stop_and_close_leave_pins_safe(gpio: FakeGPIO) -> None:
    gpio.setmode(G.BCM)
    gpio.setup(4, G.OUT, initial=G.HIGH)  # someone else's pin
    driver, rig = make(gpio)
    driver.set_outputs(0.7, -0.7)
    rig.advance(0.3)
    driver.stop()
    for wheel in (SLOT.left, SLOT.right):
        assert gpio.pwm(wheel.pwm_pin).duty_cycle == 0.0
        assert (gpio.level(wheel.in1_pin), gpio.level(wheel.in2_pin)) == (0, 0)
    speed = abs(rig.true_rpm(0))
    rig.advance(0.2)
    assert abs(rig.true_rpm(0)) < speed  # coasting down
    driver.stop()  # any number of times
    pwms = [gpio.pwm(w.pwm_pin) for w in (SLOT.left, SLOT.right)]
    driver.close()
    assert all(not p.running for p in pwms)
    for wheel in (SLOT.left, SLOT.right):
        for pin in wheel.pins().values():
            assert gpio.direction(pin) is None and gpio.edge_detection(pin) is None
    assert gpio.direction(4) == G.OUT and gpio.level(4) == 1  # not ours: untouched
    assert gpio.getmode() == G.BCM
    driver.stop()
    driver.close()
    with pytest.raises(DriverError, match="closed"):
        driver.read_encoders()
    assert not gpio.callback_errors


def test_board_numbering_already_set_is_refused_and_cleaned(gpio: FakeGPIO) -> None:
    gpio.setmode(G.BOARD)
    with pytest.raises(DriverError, match="BOARD"):
        GpioMotorDriver.from_config(SLOT, gpio)
    assert not any(name == "setup" for name, _ in gpio.calls)


def test_setup_failure_releases_pins(gpio: FakeGPIO) -> None:
    gpio.setmode(G.BCM)
    gpio.setup(SLOT.right.pwm_pin, G.OUT)
    gpio.PWM(SLOT.right.pwm_pin, 50)  # the right PWM pin is taken: PWM() will refuse
    with (
        pytest.raises(DeviceMissingError, match="PWM object already exists"),
        pytest.warns(RuntimeWarning, match="already in use"),  # as RPi.GPIO warns
    ):
        GpioMotorDriver.from_config(SLOT, gpio)
    for pin in SLOT.left.pins().values():
        assert gpio.direction(pin) is None


def test_lazy_import_of_rpi_gpio(monkeypatch: pytest.MonkeyPatch, gpio: FakeGPIO) -> None:
    monkeypatch.setitem(sys.modules, "RPi", None)  # import RPi.GPIO -> ImportError
    monkeypatch.delitem(sys.modules, "RPi.GPIO", raising=False)
    with pytest.raises(DeviceMissingError, match="RPi.GPIO"):
        GpioMotorDriver.from_config(SLOT)
    package = types.ModuleType("RPi")
    package.GPIO = gpio  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "RPi", package)
    monkeypatch.setitem(sys.modules, "RPi.GPIO", gpio)
    driver = GpioMotorDriver.from_config(SLOT)
    assert gpio.direction(SLOT.left.pwm_pin) == G.OUT
    driver.close()


# --------------------------------------------------------------------------- threads
# stop() is called on the event loop's thread (supervisor, speed loop) while set_outputs runs on
# the motor worker's thread: drivers/base.py makes stop() safe from any thread.


class _StopInTheMiddle(FakeGPIO):
    """The fake, plus: at the `at`-th pin write after `arm()`, another thread calls the
    driver's stop() and the writing thread waits (up to 0.3 s) for that stop to finish."""

    driver: GpioMotorDriver

    def arm(self, at: int) -> None:
        self._countdown = at
        self.stopper: threading.Thread | None = None

    def output(self, channel, value) -> None:  # type: ignore[no-untyped-def]
        super().output(channel, value)
        countdown = getattr(self, "_countdown", 0)
        if countdown:
            self._countdown = countdown - 1
            if self._countdown == 0:
                self.stopper = threading.Thread(target=self.driver.stop)
                self.stopper.start()
                self.stopper.join(timeout=0.3)  # a locked driver: the stop waits for us


@pytest.mark.parametrize("at", [1, 2], ids=["between-the-IN-pins", "after-the-IN-pins"])
def test_a_stop_from_another_thread_does_not_interleave_with_a_drive(at: int) -> None:
    # Unlocked, a stop landing inside _drive was undone by the rest of that drive: the wheel
    # drove on after stop() had returned (at 1), or coasted with `in_levels` saying "forward"
    # over low pins, so every later forward drive skipped the IN pins (at 2).
    gpio = _StopInTheMiddle()
    driver = GpioMotorDriver.from_config(SLOT, gpio)
    gpio.driver = driver
    driver.set_outputs(0.6, 0.6)
    driver.stop()
    gpio.arm(at)
    driver.set_outputs(0.6, 0.6)  # forward again: both IN pins of the left wheel change
    assert gpio.stopper is not None
    gpio.stopper.join(timeout=5)
    assert not gpio.stopper.is_alive()
    # the stop began during the drive and returned after it: the wheels coast
    for wheel, cfg in zip(driver._wheels, (SLOT.left, SLOT.right)):
        pins = (gpio.level(cfg.in1_pin), gpio.level(cfg.in2_pin))
        assert pins == (0, 0) and wheel.in_levels == pins, wheel.name
        assert gpio.pwm(cfg.pwm_pin).duty_cycle == 0
    driver.set_outputs(0.5, 0.5)  # and the next drive drives
    for cfg in (SLOT.left, SLOT.right):
        assert (gpio.level(cfg.in1_pin), gpio.level(cfg.in2_pin)) == (1, 0)
        assert gpio.pwm(cfg.pwm_pin).duty_cycle == 50
    driver.close()


def test_hammering_stop_from_one_thread_while_another_drives() -> None:
    gpio = FakeGPIO()
    driver = GpioMotorDriver.from_config(SLOT, gpio)
    errors: list[BaseException] = []
    done = threading.Event()

    def drive() -> None:
        try:
            for i in range(4000):
                duty = (0.2, 0.6, -0.4, 0.0)[i % 4]  # forward, reverse and coast
                driver.set_outputs(duty, -duty)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)
        finally:
            done.set()

    def hammer() -> None:
        try:
            while not done.is_set():
                driver.stop()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=drive), threading.Thread(target=hammer)]
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # switch threads often: many interleavings
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    finally:
        sys.setswitchinterval(switch)
    assert not errors and not any(t.is_alive() for t in threads)
    for wheel, cfg in zip(driver._wheels, (SLOT.left, SLOT.right)):
        assert wheel.in_levels == (gpio.level(cfg.in1_pin), gpio.level(cfg.in2_pin))
    driver.set_outputs(0.5, 0.5)
    for cfg in (SLOT.left, SLOT.right):
        assert (gpio.level(cfg.in1_pin), gpio.level(cfg.in2_pin)) == (1, 0)
    stopper = threading.Thread(target=driver.close)  # close vs stop: no error either way
    stopper.start()
    driver.stop()
    stopper.join(timeout=5)
    driver.stop()  # after close: a no-op
    assert gpio.pwm(SLOT.left.pwm_pin) is None or not gpio.pwm(SLOT.left.pwm_pin).running
