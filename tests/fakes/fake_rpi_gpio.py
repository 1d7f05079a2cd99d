"""A pin-level fake of the `RPi.GPIO` module, and a motor rig wired to its pins.

`FakeGPIO` behaves like RPi.GPIO 0.7 (and the rpi-lgpio shim, which copies its API): the
same constants, the same argument checks and the same errors for misuse (output on an input,
a second PWM object on a pin, edge detection on an output, no numbering mode set). Every
level change is recorded with a `time.monotonic()` timestamp. Pins that something outside
drives (an encoder) are set with `drive_input`, which fires edge callbacks on the caller's
thread, as RPi.GPIO fires them all on its one event thread.

`MotorRig` is that something outside: per wheel an H-bridge reading the IN1/IN2 levels and
the PWM duty, a DC motor model (tests/fakes/dc_motor.py) integrated in real time on a
background thread (~1 kHz, fixed 0.25 ms substeps), and an encoder (slot disc or quadrature)
whose edges it drives onto the encoder pins. Before any output or PWM change takes effect
the fake lets the rig integrate up to that instant (`before_change`), so a new duty applies
from the moment it was set even when the rig's thread was scheduled late.

H-bridge truth table (L298N / TB6612 alike): IN1 high + IN2 low: forward at the PWM duty;
IN1 low + IN2 high: reverse; both high: short brake; both low (or pins not outputs): coast.
"""

from __future__ import annotations

import math
import threading
import time
import types
import warnings
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from tests.fakes.dc_motor import DcMotor, DcMotorParams, boundaries_between, channel_levels

_HISTORY = 20_000  # level changes kept per pin


class FakeGPIO(types.ModuleType):
    """Stands in for the `RPi.GPIO` module (pass it as `gpio_module`, or put it in sys.modules)."""

    # constants with RPi.GPIO's values
    BOARD = 10
    BCM = 11
    OUT = 0
    IN = 1
    LOW = 0
    HIGH = 1
    PUD_OFF = 20
    PUD_DOWN = 21
    PUD_UP = 22
    RISING = 31
    FALLING = 32
    BOTH = 33
    VERSION = "0.7.1"

    def __init__(self) -> None:
        super().__init__("RPi.GPIO")
        self._lock = threading.RLock()
        self._mode: int | None = None
        self._warnings = True
        self._direction: dict[int, int] = {}  # set-up channels: OUT or IN
        self._pull: dict[int, int] = {}
        self._out_level: dict[int, int] = {}
        self._ext_level: dict[int, int] = {}  # levels driven from outside (sensors)
        self._edge: dict[int, int] = {}
        self._callbacks: dict[int, list[Callable[[int], Any]]] = {}
        self._event_flag: dict[int, bool] = {}
        self._pwm: dict[int, FakePWM] = {}
        self.history: dict[int, deque[tuple[float, int]]] = {}
        self.callback_errors: list[BaseException] = []
        self.calls: list[tuple[str, tuple[Any, ...]]] = []  # API calls, in order
        #: called before any output level or PWM change takes effect (the rig integrates
        #: the motors up to that instant, so a change applies at the time it was made even
        #: when the rig's thread was scheduled late)
        self.before_change: Callable[[], None] | None = None
        self.PWM = self._make_pwm_class()

    # ------------------------------------------------------------------ checks
    def _need_mode(self) -> None:
        if self._mode is None:
            raise RuntimeError(
                "Please set pin numbering mode using GPIO.setmode(GPIO.BOARD) or "
                "GPIO.setmode(GPIO.BCM)"
            )

    def _check_channel(self, channel: int) -> None:
        self._need_mode()
        valid = range(0, 28) if self._mode == self.BCM else range(1, 41)
        if not isinstance(channel, int) or channel not in valid:
            raise ValueError("The channel sent is invalid on a Raspberry Pi")

    @staticmethod
    def _channels(channel: int | Iterable[int]) -> list[int]:
        return list(channel) if isinstance(channel, (list, tuple)) else [channel]  # type: ignore[list-item]

    def _changing(self) -> None:
        hook = self.before_change
        if hook is not None:
            hook()

    def _record(self, channel: int, level: int) -> None:
        self.history.setdefault(channel, deque(maxlen=_HISTORY)).append((time.monotonic(), level))

    # ------------------------------------------------------------------ API
    def setwarnings(self, flag: bool) -> None:
        self._warnings = bool(flag)

    def setmode(self, mode: int) -> None:
        if mode not in (self.BOARD, self.BCM):
            raise ValueError("An invalid mode was passed to setmode()")
        with self._lock:
            if self._mode is not None and self._mode != mode:
                raise ValueError("A different mode has already been set!")
            self._mode = mode
            self.calls.append(("setmode", (mode,)))

    def getmode(self) -> int | None:
        return self._mode

    def setup(
        self,
        channel: int | Iterable[int],
        direction: int,
        pull_up_down: int = PUD_OFF,
        initial: int = -1,
    ) -> None:
        if direction not in (self.IN, self.OUT):
            raise ValueError("An invalid direction was passed to setup()")
        if direction == self.OUT and pull_up_down != self.PUD_OFF:
            raise ValueError("pull_up_down parameter is not valid for outputs")
        if pull_up_down not in (self.PUD_OFF, self.PUD_DOWN, self.PUD_UP):
            raise ValueError(
                "Invalid value for pull_up_down - should be either PUD_OFF, PUD_UP or PUD_DOWN"
            )
        with self._lock:
            for ch in self._channels(channel):
                self._check_channel(ch)
                if ch in self._direction and self._warnings:
                    warnings.warn(
                        "This channel is already in use, continuing anyway.",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                self.calls.append(("setup", (ch, direction, pull_up_down, initial)))
                self._direction[ch] = direction
                self._pull[ch] = pull_up_down
                if direction == self.OUT:
                    level = 0 if initial == -1 else int(bool(initial))
                    self._out_level[ch] = level
                    self._record(ch, level)
                else:
                    self._out_level.pop(ch, None)
                    self._record(ch, self._input_level(ch))

    def output(self, channel: int | Iterable[int], value: int | Iterable[int]) -> None:
        channels = self._channels(channel)
        if isinstance(value, (list, tuple)):
            values = self._channels(value)
        else:
            values = [value] * len(channels)
        if len(values) != len(channels):
            raise RuntimeError("Number of channels != number of values")
        self._changing()
        with self._lock:
            for ch, val in zip(channels, values):
                self._check_channel(ch)
                if self._direction.get(ch) != self.OUT:
                    raise RuntimeError("The GPIO channel has not been set up as an OUTPUT")
                level = int(bool(val))
                self.calls.append(("output", (ch, level)))
                if self._out_level.get(ch) != level:
                    self._out_level[ch] = level
                    self._record(ch, level)

    def input(self, channel: int) -> int:
        with self._lock:
            self._check_channel(channel)
            if channel not in self._direction:
                raise RuntimeError("You must setup() the GPIO channel first")
            if self._direction[channel] == self.OUT:
                return self._out_level[channel]
            return self._input_level(channel)

    def _input_level(self, channel: int) -> int:
        if channel in self._ext_level:
            return self._ext_level[channel]
        return 1 if self._pull.get(channel) == self.PUD_UP else 0

    def add_event_detect(
        self,
        channel: int,
        edge: int,
        callback: Callable[[int], Any] | None = None,
        bouncetime: int | None = None,
    ) -> None:
        with self._lock:
            self._check_channel(channel)
            if self._direction.get(channel) != self.IN:
                raise RuntimeError("You must setup() the GPIO channel as an input first")
            if edge not in (self.RISING, self.FALLING, self.BOTH):
                raise ValueError("The edge must be set to RISING, FALLING or BOTH")
            if bouncetime is not None and bouncetime <= 0:
                raise ValueError("Bouncetime must be greater than 0")
            if channel in self._edge:
                raise RuntimeError(
                    "Conflicting edge detection already enabled for this GPIO channel"
                )
            self.calls.append(("add_event_detect", (channel, edge, bouncetime)))
            self._edge[channel] = edge
            self._event_flag[channel] = False
            self._callbacks[channel] = [callback] if callback is not None else []

    def add_event_callback(self, channel: int, callback: Callable[[int], Any]) -> None:
        with self._lock:
            self._check_channel(channel)
            if channel not in self._edge:
                raise RuntimeError(
                    "Add event detection using add_event_detect first before adding a callback"
                )
            self._callbacks[channel].append(callback)

    def remove_event_detect(self, channel: int) -> None:
        with self._lock:
            self._check_channel(channel)
            self.calls.append(("remove_event_detect", (channel,)))
            self._edge.pop(channel, None)
            self._callbacks.pop(channel, None)
            self._event_flag.pop(channel, None)

    def event_detected(self, channel: int) -> bool:
        with self._lock:
            flag = self._event_flag.get(channel, False)
            if channel in self._event_flag:
                self._event_flag[channel] = False
            return flag

    def cleanup(self, channel: int | Iterable[int] | None = None) -> None:
        with self._lock:
            chans = list(self._direction) if channel is None else self._channels(channel)
            self.calls.append(("cleanup", tuple(chans) if channel is not None else ()))
            for ch in chans:
                self._edge.pop(ch, None)
                self._callbacks.pop(ch, None)
                self._event_flag.pop(ch, None)
                pwm = self._pwm.pop(ch, None)
                if pwm is not None:
                    pwm._running = False
                if self._direction.pop(ch, None) == self.OUT:
                    self._out_level.pop(ch, None)
                    self._record(ch, -1)  # -1: released (input, floating)
                self._pull.pop(ch, None)
            if channel is None:
                self._mode = None

    # ------------------------------------------------------------------ PWM
    def _make_pwm_class(self) -> type[FakePWM]:
        gpio = self

        class PWM(FakePWM):
            def __init__(self, channel: int, frequency: float) -> None:
                super().__init__(gpio, channel, frequency)

        return PWM

    # ------------------------------------------------------------------ the outside world
    def drive_input(self, channel: int, level: int) -> None:
        """A device drives `channel` to `level`; fires edge callbacks like RPi.GPIO's thread."""
        level = int(bool(level))
        with self._lock:
            before = self._input_level(channel) if channel in self._direction else None
            self._ext_level[channel] = level
            if self._direction.get(channel) != self.IN or before == level:
                return
            self._record(channel, level)
            edge = self._edge.get(channel)
            if edge is None:
                return
            rising = level == 1
            if not (edge == self.BOTH or (edge == self.RISING) == rising):
                return
            self._event_flag[channel] = True
            callbacks = list(self._callbacks.get(channel, ()))
        for cb in callbacks:  # outside the lock: callbacks call input()
            try:
                cb(channel)
            except BaseException as exc:  # RPi.GPIO prints and carries on
                self.callback_errors.append(exc)

    def direction(self, channel: int) -> int | None:
        """OUT, IN or None (not set up / cleaned up)."""
        return self._direction.get(channel)

    def pull(self, channel: int) -> int | None:
        return self._pull.get(channel)

    def level(self, channel: int) -> int | None:
        """Output level of an output pin; None when the pin is not an output."""
        return self._out_level.get(channel)

    def edge_detection(self, channel: int) -> int | None:
        return self._edge.get(channel)

    def pwm(self, channel: int) -> FakePWM | None:
        return self._pwm.get(channel)

    def effective_duty(self, channel: int) -> float:
        """Fraction of time `channel` is high: the PWM duty while one runs, else its level."""
        with self._lock:
            pwm = self._pwm.get(channel)
            if pwm is not None and pwm._running:
                return pwm.duty_cycle / 100.0
            return float(self._out_level.get(channel, 0))


class FakePWM:
    """RPi.GPIO's software PWM object on one output channel."""

    def __init__(self, gpio: FakeGPIO, channel: int, frequency: float) -> None:
        with gpio._lock:
            gpio._check_channel(channel)
            if gpio._direction.get(channel) != gpio.OUT:
                raise RuntimeError("You must setup() the GPIO channel as an output first")
            if channel in gpio._pwm:
                raise RuntimeError("A PWM object already exists for this GPIO channel")
            if not frequency > 0.0:
                raise ValueError("frequency must be greater than 0.0")
            self._gpio = gpio
            self.channel = channel
            self.frequency = float(frequency)
            self.duty_cycle = 0.0
            self._running = False
            self.events: list[tuple[float, str, float]] = []  # (time, what, value)
            gpio._pwm[channel] = self

    def _log(self, what: str, value: float) -> None:
        self.events.append((time.monotonic(), what, value))

    @staticmethod
    def _check_duty(dutycycle: float) -> float:
        if not 0.0 <= dutycycle <= 100.0:
            raise ValueError("dutycycle must have a value from 0.0 to 100.0")
        return float(dutycycle)

    def start(self, dutycycle: float) -> None:
        self._gpio._changing()
        with self._gpio._lock:
            self.duty_cycle = self._check_duty(dutycycle)
            self._running = True
            self._log("start", self.duty_cycle)

    def ChangeDutyCycle(self, dutycycle: float) -> None:  # noqa: N802 (RPi.GPIO's name)
        self._gpio._changing()
        with self._gpio._lock:
            self.duty_cycle = self._check_duty(dutycycle)
            self._log("duty", self.duty_cycle)

    def ChangeFrequency(self, frequency: float) -> None:  # noqa: N802
        if not frequency > 0.0:
            raise ValueError("frequency must be greater than 0.0")
        with self._gpio._lock:
            self.frequency = float(frequency)
            self._log("frequency", self.frequency)

    def stop(self) -> None:
        self._gpio._changing()
        with self._gpio._lock:
            self._running = False
            self._log("stop", 0.0)
            if self._gpio._pwm.get(self.channel) is self:
                del self._gpio._pwm[self.channel]

    @property
    def running(self) -> bool:
        return self._running


# --------------------------------------------------------------------------- the rig


@dataclass
class RigWheel:
    """One wheel's wiring and mechanics on the rig."""

    pwm_pin: int
    in1_pin: int
    in2_pin: int
    encoder_a_pin: int
    encoder_b_pin: int | None = None
    counts_per_rev: float = 20.0  # channel-A pulses per wheel revolution
    params: DcMotorParams = field(default_factory=DcMotorParams)
    slot_duty: float = 0.5  # fraction of a period channel A is high
    motor: DcMotor = field(init=False)

    def __post_init__(self) -> None:
        self.motor = DcMotor(self.params)

    @property
    def pulses(self) -> float:
        return self.motor.theta / (2.0 * math.pi) * self.counts_per_rev


class MotorRig:
    """Wheels wired to a FakeGPIO, integrated in real time on a background thread.

    Use as a context manager (or start()/stop()). `wheels[i].motor.load_torque` is the
    settable load; `true_rpm(i)` the model's speed, to check the driver against. The model
    has no randomness: runs differ only by real-time scheduling, which the driver meets on
    a Pi too; `advance()` integrates by hand for tests that want no thread at all.
    """

    SUBSTEP_S = 0.00025

    def __init__(self, gpio: FakeGPIO, wheels: list[RigWheel], *, period_s: float = 0.001) -> None:
        self.gpio = gpio
        self.wheels = wheels
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self._last: float | None = None  # model time reached, while running in real time
        self.steps = 0
        self.max_gap_s = 0.0  # longest real-time gap integrated in one go (scheduling health)
        for wheel in wheels:  # sensors drive their outputs from power-on
            a, b = channel_levels(wheel.pulses, wheel.slot_duty)
            gpio.drive_input(wheel.encoder_a_pin, a)
            if wheel.encoder_b_pin is not None:
                gpio.drive_input(wheel.encoder_b_pin, b)

    @classmethod
    def from_config(cls, gpio: FakeGPIO, cfg: Any, **kwargs: Any) -> MotorRig:
        """Wheels wired as a MotorsConfig says (left, right)."""
        wheels = [
            RigWheel(
                w.pwm_pin, w.in1_pin, w.in2_pin, w.encoder_a_pin, w.encoder_b_pin, w.counts_per_rev
            )
            for w in (cfg.left, cfg.right)
        ]
        return cls(gpio, wheels, **kwargs)

    def __enter__(self) -> MotorRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self._stop.clear()
        self._last = time.monotonic()
        self.gpio.before_change = self.catch_up
        self._thread = threading.Thread(target=self._run, name="motor-rig", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.gpio.before_change = None
        self._last = None

    def true_rpm(self, index: int) -> float:
        return self.wheels[index].motor.rpm

    def bridge(self, wheel: RigWheel) -> tuple[str, float]:
        """What the H-bridge applies now: (mode, signed duty)."""
        in1 = self.gpio.level(wheel.in1_pin)
        in2 = self.gpio.level(wheel.in2_pin)
        duty = (
            self.gpio.effective_duty(wheel.pwm_pin)
            if self.gpio.direction(wheel.pwm_pin) == FakeGPIO.OUT
            else 0.0
        )
        if in1 == 1 and in2 == 0:
            return "drive", duty
        if in1 == 0 and in2 == 1:
            return "drive", -duty
        if in1 == 1 and in2 == 1:
            return "brake", 0.0
        return "coast", 0.0

    def _run(self) -> None:
        while not self._stop.is_set():
            time.sleep(self.period_s)
            self.catch_up()

    def catch_up(self) -> None:
        """Integrate the motors up to now (rig thread, and before every output change)."""
        with self._lock:
            if self._last is None:
                return
            now = time.monotonic()
            elapsed, self._last = now - self._last, now
            self.max_gap_s = max(self.max_gap_s, elapsed)
            if elapsed > 0:
                self.advance(min(elapsed, 0.2))  # beyond 0.2 s the test is broken anyway

    def advance(self, seconds: float) -> None:
        """Integrate `seconds` of motion in fixed substeps, driving encoder edges as they occur."""
        n = max(1, round(seconds / self.SUBSTEP_S))
        h = seconds / n
        with self._lock:
            for _ in range(n):
                for wheel in self.wheels:
                    mode, duty = self.bridge(wheel)
                    before = wheel.pulses
                    wheel.motor.step(mode, duty, h)  # type: ignore[arg-type]
                    self._emit_edges(wheel, before, wheel.pulses)
                self.steps += 1

    def _emit_edges(self, wheel: RigWheel, old: float, new: float) -> None:
        direction = 1.0 if new > old else -1.0
        for x in boundaries_between(old, new, wheel.slot_duty):
            a, b = channel_levels(x + direction * 1e-9, wheel.slot_duty)
            self.gpio.drive_input(wheel.encoder_a_pin, a)
            if wheel.encoder_b_pin is not None:
                self.gpio.drive_input(wheel.encoder_b_pin, b)
