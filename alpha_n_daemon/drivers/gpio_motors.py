"""Two wheels on the Pi's own GPIO: a dual H-bridge (L298N / TB6612 style) and encoders.

Per wheel: IN1/IN2 set the direction (IN1 high + IN2 low: forward, the reverse: backward),
one PWM pin drives the bridge's enable/PWM input with RPi.GPIO's software PWM, and the
encoder pins raise `GPIO.BOTH` edge callbacks counted by drivers/encoders.py. No
`bouncetime`: RPi.GPIO's debounce drops the real edges of a fast encoder.

Only the RPi.GPIO API that the rpi-lgpio shim (the Pi 5 replacement) also provides is used:
setmode/getmode, setup, output, PWM(start, ChangeDutyCycle, stop), add_event_detect,
remove_event_detect, cleanup(channels), input.

Stop means coast: duty 0 and both IN pins low. On an L298N a low enable is "free running
stop" and on a TB6612 IN1 = IN2 = low is "stop (high impedance)", so both chips let the
wheel roll out instead of short-braking it (which jolts a payload and, on a slope, is no
better than the speed loop ramping down).

`inverted` is for a wheel mounted mirrored: the duty sent to its motor and the counts read
from its encoder are both negated, so "forward" and "counts grow" mean the robot's forward.

Threads: `set_outputs` runs on the motor worker's thread while `stop` may come from any
thread (the supervisor and the speed loop call it on the event loop's). One lock makes
each of set_outputs, stop and close whole: a stop never interleaves with a half-done
`_drive` (which would leave `in_levels` out of step with the pins, so a later drive skips
the direction pins and the wheel only coasts), and a stop that returns has left both wheels
coasting unless a later set_outputs drives them again. Encoder reads need no lock.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import structlog

from alpha_n_daemon.drivers.base import (
    DeviceMissingError,
    DriverError,
    EncoderReading,
    MotorDriver,
)
from alpha_n_daemon.drivers.encoders import (
    DEFAULT_STALE_AFTER_S,
    EncoderSnapshot,
    QuadratureEncoder,
    SlotEncoder,
)
from alpha_n_daemon.motors.config import MotorsConfig, WheelConfig

log = structlog.get_logger(__name__)


def import_rpi_gpio() -> Any:
    """The RPi.GPIO module (or the rpi-lgpio shim that installs under the same name)."""
    try:
        import RPi.GPIO as gpio  # noqa: N813
    except ImportError as exc:
        raise DeviceMissingError(
            "motors: driver = \"gpio\" needs the RPi.GPIO module, which is not installed "
            "(pip install 'alpha-n-daemon[pi]'; on a Raspberry Pi 5 install rpi-lgpio, "
            f"which provides the same module): {exc}"
        ) from exc
    except RuntimeError as exc:  # RPi.GPIO refuses to import off a Pi
        raise DeviceMissingError(f"motors: RPi.GPIO cannot run here: {exc}") from exc
    return gpio


def check_duty(name: str, duty: float) -> float:
    """A duty from the speed loop: finite and within [-1, 1], else the caller has a bug."""
    if not math.isfinite(duty) or abs(duty) > 1.0:
        raise ValueError(f"{name} duty must be a number in [-1, 1], got {duty!r}")
    return float(duty)


@dataclass
class _Wheel:
    """One wheel's pins, PWM object and counter."""

    name: str
    cfg: WheelConfig
    pwm: Any
    encoder: SlotEncoder | QuadratureEncoder
    in_levels: tuple[int, int] = (0, 0)

    @property
    def sign(self) -> int:
        return -1 if self.cfg.inverted else 1


class GpioMotorDriver(MotorDriver):
    """MotorDriver on RPi.GPIO. Build with `from_config`; tests pass a fake module."""

    def __init__(
        self,
        gpio: Any,
        left: WheelConfig,
        right: WheelConfig,
        pwm_hz: int = 1000,
        *,
        stale_after_s: float = DEFAULT_STALE_AFTER_S,
    ) -> None:
        if left.decoded_counts_per_rev != right.decoded_counts_per_rev:
            raise ValueError(
                "GpioMotorDriver: both wheels must decode the same counts per revolution "
                f"({left.decoded_counts_per_rev:g} vs {right.decoded_counts_per_rev:g})"
            )
        self._gpio = gpio
        self.counts_per_wheel_rev = left.decoded_counts_per_rev
        self._stale_after_s = stale_after_s
        self._closed = False
        #: held by set_outputs, stop and close (see the module docstring); reentrant so close
        #: can call stop
        self._lock = threading.RLock()
        #: host monotonic time of the last read_encoders(); the counts are live, so their
        #: age is 0 (SerialMotorDriver has the same two attributes, with real values)
        self.sampled_at: float | None = None
        self.sample_age_s = 0.0
        self._pins: list[int] = []  # set up by us, released by close()
        self._detects: list[int] = []
        self._wheels: list[_Wheel] = []
        try:
            mode = gpio.getmode()
            if mode is not None and mode != gpio.BCM:
                raise DriverError(
                    "motors: GPIO numbering mode is already BOARD; the motor pins are BCM "
                    "numbers and need GPIO.setmode(GPIO.BCM)"
                )
            gpio.setmode(gpio.BCM)
            for name, cfg in (("left", left), ("right", right)):
                self._wheels.append(self._setup_wheel(name, cfg, pwm_hz))
        except DriverError:
            self._release()
            raise
        except (RuntimeError, ValueError, OSError) as exc:
            self._release()
            raise DeviceMissingError(f"motors: GPIO setup failed: {exc}") from exc
        log.info(
            "gpio motors ready",
            pwm_hz=pwm_hz,
            left=left.pins(),
            right=right.pins(),
            counts_per_wheel_rev=self.counts_per_wheel_rev,
        )

    @classmethod
    def from_config(cls, cfg: MotorsConfig, gpio_module: Any = None) -> GpioMotorDriver:
        """The driver for `[motors]`; imports RPi.GPIO only now, unless a module is given."""
        gpio = gpio_module if gpio_module is not None else import_rpi_gpio()
        return cls(gpio, cfg.left, cfg.right, cfg.pwm_hz)

    # ------------------------------------------------------------------ setup
    def _setup_wheel(self, name: str, cfg: WheelConfig, pwm_hz: int) -> _Wheel:
        gpio = self._gpio
        for pin in (cfg.in1_pin, cfg.in2_pin, cfg.pwm_pin):
            gpio.setup(pin, gpio.OUT, initial=gpio.LOW)
            self._pins.append(pin)
        pwm = gpio.PWM(cfg.pwm_pin, pwm_hz)
        pwm.start(0)
        pull = {"up": gpio.PUD_UP, "down": gpio.PUD_DOWN, "off": gpio.PUD_OFF}[cfg.encoder_pull]
        encoder: SlotEncoder | QuadratureEncoder
        if cfg.encoder_b_pin is None:
            gpio.setup(cfg.encoder_a_pin, gpio.IN, pull_up_down=pull)
            self._pins.append(cfg.encoder_a_pin)
            encoder = SlotEncoder()
            edge_pins = [cfg.encoder_a_pin]
        else:
            a_pin, b_pin = cfg.encoder_a_pin, cfg.encoder_b_pin
            for pin in (a_pin, b_pin):
                gpio.setup(pin, gpio.IN, pull_up_down=pull)
                self._pins.append(pin)
            encoder = QuadratureEncoder(lambda: gpio.input(a_pin), lambda: gpio.input(b_pin))
            edge_pins = [a_pin, b_pin]
        wheel = _Wheel(name, cfg, pwm, encoder)
        for pin in edge_pins:
            gpio.add_event_detect(pin, gpio.BOTH, callback=encoder.on_edge)
            self._detects.append(pin)
        return wheel

    # ------------------------------------------------------------------ MotorDriver
    def set_outputs(self, left: float, right: float) -> None:
        duties = (check_duty("left", left), check_duty("right", right))
        with self._lock:
            if self._closed:
                raise DriverError("motors: set_outputs() on a closed GPIO motor driver")
            for wheel, duty in zip(self._wheels, duties):
                self._drive(wheel, wheel.sign * duty)

    def _drive(self, wheel: _Wheel, motor_duty: float) -> None:
        gpio = self._gpio
        if motor_duty > 0:
            levels = (1, 0)
        elif motor_duty < 0:
            levels = (0, 1)
        else:
            levels = (0, 0)
        if levels != wheel.in_levels:
            # Lower the pin that goes low first: a reversal passes through coast (0, 0),
            # never through brake (1, 1).
            pins = (wheel.cfg.in1_pin, wheel.cfg.in2_pin)
            order = sorted(range(2), key=lambda i: levels[i])
            for i in order:
                gpio.output(pins[i], gpio.HIGH if levels[i] else gpio.LOW)
            wheel.in_levels = levels
        wheel.pwm.ChangeDutyCycle(min(100.0, abs(motor_duty) * 100.0))
        if isinstance(wheel.encoder, SlotEncoder):
            wheel.encoder.set_direction(motor_duty)

    def read_encoders(self) -> EncoderReading:
        if self._closed:
            raise DriverError("motors: read_encoders() on a closed GPIO motor driver")
        self.sampled_at = time.monotonic()
        left, right = (self._snapshot(w) for w in self._wheels)
        return EncoderReading(
            left_counts=left.counts,
            right_counts=right.counts,
            left_edge_interval_s=left.edge_interval_s,
            right_edge_interval_s=right.edge_interval_s,
        )

    def _snapshot(self, wheel: _Wheel) -> EncoderSnapshot:
        snap = wheel.encoder.snapshot(self._stale_after_s)
        if wheel.sign < 0:
            snap = EncoderSnapshot(
                -snap.counts, snap.edge_interval_s, snap.last_edge_age_s, snap.edges, snap.errors
            )
        return snap

    def encoder_snapshots(self) -> tuple[EncoderSnapshot, EncoderSnapshot]:
        """(left, right) counters with edge and error totals, for diagnostics."""
        left, right = (self._snapshot(w) for w in self._wheels)
        return left, right

    def stop(self) -> None:
        """Coast both wheels: duty 0, IN1 = IN2 = low. Never raises; safe from any thread
        (waits for a set_outputs in progress, then stops)."""
        with self._lock:
            if self._closed:
                return
            for wheel in self._wheels:
                try:
                    wheel.pwm.ChangeDutyCycle(0)
                    self._gpio.output(wheel.cfg.in1_pin, self._gpio.LOW)
                    self._gpio.output(wheel.cfg.in2_pin, self._gpio.LOW)
                    wheel.in_levels = (0, 0)
                except Exception as exc:  # noqa: BLE001 (stop must reach the other wheel)
                    wheel.in_levels = (-1, -1)  # unknown: the next drive sets both pins
                    log.error("motor stop failed", wheel=wheel.name, error=str(exc))

    def close(self) -> None:
        """Stop, stop the PWM, remove edge detection, release our pins (only ours)."""
        with self._lock:
            if self._closed:
                return
            self.stop()
            self._release()
            self._closed = True

    def _release(self) -> None:
        for wheel in self._wheels:
            try:
                wheel.pwm.stop()
            except Exception as exc:  # noqa: BLE001
                log.warning("PWM stop failed", wheel=wheel.name, error=str(exc))
        for pin in self._detects:
            try:
                self._gpio.remove_event_detect(pin)
            except Exception as exc:  # noqa: BLE001
                log.warning("remove_event_detect failed", pin=pin, error=str(exc))
        if self._pins:
            try:
                self._gpio.cleanup(self._pins)
            except Exception as exc:  # noqa: BLE001
                log.warning("GPIO cleanup failed", pins=self._pins, error=str(exc))
        self._detects = []
        self._pins = []
