"""`[motors]` config section: which motor driver, how each wheel is wired, the speed loop.

```toml
[motors]
driver = "gpio"            # "gpio" | "serial" | "sim"
pwm_hz = 1000
max_rpm = 300
edge_rate_limit_hz = 1000
[motors.left]              # [motors.right] likewise; omitted keys keep the side's defaults
pwm_pin = 12
in1_pin = 5
in2_pin = 6
encoder_a_pin = 17
# encoder_b_pin = 27       # present: quadrature; absent: single-channel slot disc
counts_per_rev = 20
[motors.serial]
port = "/dev/ttyACM0"
[motors.speed_loop]
kp = 0.002
```

Pins are BCM numbers. Default wiring (so `driver = "sim"` alone is valid):

| wheel | pwm | in1 | in2 | encoder A | encoder B (suggested, off by default) |
|-------|-----|-----|-----|-----------|---------------------------------------|
| left  | 12  | 5   | 6   | 17        | 27                                    |
| right | 13  | 20  | 21  | 22        | 23                                    |

`counts_per_rev` is what the encoder's data sheet states: pulses per wheel revolution on
channel A (slots of a slot disc; lines x gear ratio of a motor-shaft quadrature encoder). The
drivers count every edge, so one revolution decodes to 2 x counts_per_rev counts with a
single channel (both edges of A) and 4 x counts_per_rev with quadrature (both edges of A and B).

For `driver = "serial"` the pins are the microcontroller's business and are not used; only
`counts_per_rev`, `inverted` and whether `encoder_b_pin` is set (the board decodes quadrature)
matter there.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, model_validator

from alpha_n_daemon.config_base import StrictModel

#: BCM numbers of the GPIOs on the Pi's 40-pin header.
MAX_BCM_PIN = 27


def _check_bcm_pin(pin: int) -> int:
    if not 0 <= pin <= MAX_BCM_PIN:
        raise ValueError(
            f"BCM pin {pin:g} does not exist on the Pi's header (valid: 0..{MAX_BCM_PIN})"
        )
    return pin


BcmPin = Annotated[int, Field(strict=True), AfterValidator(_check_bcm_pin)]

_PIN_FIELDS: tuple[str, ...] = ("pwm_pin", "in1_pin", "in2_pin", "encoder_a_pin", "encoder_b_pin")


class WheelConfig(StrictModel):
    """One wheel: an H-bridge channel (IN1/IN2 direction + PWM enable) and its encoder."""

    pwm_pin: BcmPin = Field(description="PWM (enable) input of the H-bridge channel")
    in1_pin: BcmPin = Field(description="direction input 1 (high with IN2 low: forward)")
    in2_pin: BcmPin = Field(description="direction input 2 (high with IN1 low: reverse)")
    encoder_a_pin: BcmPin = Field(description="encoder channel A (or the slot sensor)")
    encoder_b_pin: BcmPin | None = Field(
        default=None, description="encoder channel B; set: quadrature, unset: single-channel"
    )
    counts_per_rev: float = Field(
        default=20.0,
        ge=1.0,
        le=1_000_000.0,
        description="pulses per wheel revolution on channel A (slots, or lines x gear ratio)",
    )
    inverted: bool = Field(
        default=False,
        description="the wheel is mounted mirrored: flips both its drive and its count sign",
    )
    encoder_pull: Literal["up", "down", "off"] = Field(
        default="up",
        description="internal pull on the encoder inputs (open-collector sensors need 'up')",
    )

    @property
    def quadrature(self) -> bool:
        """True when the wheel has an A/B quadrature encoder (encoder_b_pin set)."""
        return self.encoder_b_pin is not None

    @property
    def edges_per_count(self) -> int:
        """Decoded counts per channel-A pulse: 4 for quadrature, 2 for one channel."""
        return 4 if self.quadrature else 2

    @property
    def decoded_counts_per_rev(self) -> float:
        """Counts the driver reports per wheel revolution (every edge counted)."""
        return self.counts_per_rev * self.edges_per_count

    def pins(self) -> dict[str, int]:
        """Field name -> BCM pin, for every pin this wheel uses."""
        used = {name: getattr(self, name) for name in _PIN_FIELDS}
        return {name: pin for name, pin in used.items() if pin is not None}


DEFAULT_LEFT: dict[str, Any] = {"pwm_pin": 12, "in1_pin": 5, "in2_pin": 6, "encoder_a_pin": 17}
DEFAULT_RIGHT: dict[str, Any] = {"pwm_pin": 13, "in1_pin": 20, "in2_pin": 21, "encoder_a_pin": 22}


class SerialLinkConfig(StrictModel):
    """`[motors.serial]`: the link to a microcontroller motor board
    (docs/serial-motor-protocol.md)."""

    port: str | None = Field(
        default=None, description="serial device of the board, e.g. /dev/ttyACM0 (required)"
    )
    baud: int = Field(default=115200, ge=1200, le=4_000_000)
    timeout_s: float = Field(
        default=0.02, gt=0.0, le=1.0, description="read timeout of the reader thread's polls"
    )
    write_timeout_s: float = Field(default=0.1, gt=0.0, le=5.0)
    link_timeout_s: float = Field(
        default=0.2,
        gt=0.0,
        le=5.0,
        description="read_encoders() fails when no valid telemetry arrived for this long",
    )
    connect_timeout_s: float = Field(
        default=3.0,
        gt=0.0,
        le=30.0,
        description="wait for the first telemetry at start (an Arduino resets when opened)",
    )
    max_bad_frames: int = Field(
        default=10,
        ge=1,
        le=10_000,
        description="consecutive corrupt frames that count as a dead link",
    )


class SpeedLoopConfig(StrictModel):
    """`[motors.speed_loop]`: the per-wheel speed PID, its estimator and its watchdogs.

    Gains are in duty per RPM (kp), duty per RPM-second (ki), duty-seconds per RPM (kd);
    the feed-forward is `kff * target_rpm / max_rpm`. The defaults suit a wheel motor whose
    no-load speed is a little above max_rpm at full duty with a ~0.1 s mechanical time constant.
    """

    rate_hz: float = Field(default=50.0, ge=20.0, le=500.0, description="loop rate")
    kp: float = Field(default=0.002, ge=0.0, le=10.0)
    ki: float = Field(default=0.02, ge=0.0, le=100.0)
    kd: float = Field(default=0.0, ge=0.0, le=10.0)
    kff: float = Field(default=1.0, ge=0.0, le=2.0)
    d_filter_s: float = Field(
        default=0.02,
        ge=0.0,
        le=10.0,
        description="time constant of the derivative's low-pass filter",
    )
    reference_lag_s: float = Field(
        default=0.15,
        ge=0.0,
        le=2.0,
        description="lag of the reference model the feedback tracks: the wheel's speed time "
        "constant plus about half the estimator window (0: track the ramped target directly)",
    )
    accel_rpm_per_s: float = Field(
        default=600.0, gt=0.0, le=1_000_000.0, description="ramp limit on the target wheel speed"
    )
    max_duty: float = Field(default=1.0, gt=0.0, le=1.0)
    window_s: float = Field(
        default=0.1, gt=0.0, le=2.0, description="RPM estimator's counting window"
    )
    stall_timeout_s: float = Field(default=0.5, gt=0.0, le=10.0)
    stall_min_duty: float = Field(
        default=0.3, gt=0.0, le=1.0, description="duty at or above which a still wheel stalls"
    )
    command_timeout_s: float = Field(
        default=0.5,
        gt=0.0,
        le=5.0,
        description="no fresh speed command for this long: motors off",
    )

    @model_validator(mode="after")
    def _check_timing(self) -> SpeedLoopConfig:
        period = 1.0 / self.rate_hz
        if self.window_s < 2.0 * period:
            raise ValueError(
                f"motors.speed_loop: window_s = {self.window_s:g} is shorter than two loop periods "
                f"({2.0 * period:g} s at rate_hz = {self.rate_hz:g}); the estimator needs at least "
                "two samples in its window"
            )
        if self.command_timeout_s <= period:
            raise ValueError(
                f"motors.speed_loop: command_timeout_s = {self.command_timeout_s:g} must be longer "
                f"than one loop period ({period:g} s at rate_hz = {self.rate_hz:g})"
            )
        if self.stall_min_duty > self.max_duty:
            raise ValueError(
                f"motors.speed_loop: stall_min_duty = {self.stall_min_duty:g} exceeds max_duty = "
                f"{self.max_duty:g}, so the stall detector could never fire"
            )
        return self


class MotorsConfig(StrictModel):
    """`[motors]`: driver choice, wheel wiring, link and speed loop."""

    driver: Literal["gpio", "serial", "sim"] = "sim"
    pwm_hz: int = Field(
        default=1000, ge=1, le=20_000, description="H-bridge PWM frequency (RPi.GPIO: software)"
    )
    max_rpm: float = Field(default=300.0, ge=1.0, le=10_000.0)
    edge_rate_limit_hz: float = Field(
        default=1000.0,
        gt=0.0, le=10_000_000.0,
        description="most encoder edges per second (both wheels) Python GPIO callbacks can take",
    )
    left: WheelConfig = Field(default_factory=lambda: WheelConfig(**DEFAULT_LEFT))
    right: WheelConfig = Field(default_factory=lambda: WheelConfig(**DEFAULT_RIGHT))
    serial: SerialLinkConfig = Field(default_factory=SerialLinkConfig)
    speed_loop: SpeedLoopConfig = Field(default_factory=SpeedLoopConfig)

    @model_validator(mode="before")
    @classmethod
    def _fill_wheel_defaults(cls, data: Any) -> Any:
        # A partial [motors.left] table (say only counts_per_rev) keeps that side's default
        # pins instead of failing on the missing ones.
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for side, defaults in (("left", DEFAULT_LEFT), ("right", DEFAULT_RIGHT)):
            given = data.get(side)
            if isinstance(given, dict):
                data[side] = {**defaults, **given}
        return data

    @model_validator(mode="after")
    def _check_wiring(self) -> MotorsConfig:
        self._check_unique_pins()
        if self.left.decoded_counts_per_rev != self.right.decoded_counts_per_rev:
            raise ValueError(
                "motors: the left and right encoders decode different counts per revolution "
                f"({self.left.decoded_counts_per_rev:g} vs {self.right.decoded_counts_per_rev:g}"
                "); the drivers report one counts_per_wheel_rev for both wheels, so give both "
                "the same counts_per_rev and the same encoder kind"
            )
        if self.driver == "gpio":
            self._check_edge_rate()
        if self.driver == "serial" and not self.serial.port:
            raise ValueError(
                'motors.serial.port is required when motors.driver = "serial" '
                '(e.g. port = "/dev/ttyACM0")'
            )
        return self

    def _check_unique_pins(self) -> None:
        owner: dict[int, str] = {}
        for side in ("left", "right"):
            wheel: WheelConfig = getattr(self, side)
            for name, pin in wheel.pins().items():
                where = f"motors.{side}.{name}"
                if pin in owner:
                    raise ValueError(
                        f"motors: BCM pin {pin} is used twice: {owner[pin]} and {where}"
                    )
                owner[pin] = where

    def edge_rate_hz(self, side: Literal["left", "right"]) -> float:
        """Encoder edges per second one wheel produces at max_rpm."""
        wheel: WheelConfig = getattr(self, side)
        return wheel.decoded_counts_per_rev * self.max_rpm / 60.0

    def total_edge_rate_hz(self) -> float:
        """Edges per second of both wheels at max_rpm: all GPIO callbacks share one thread."""
        return self.edge_rate_hz("left") + self.edge_rate_hz("right")

    def _check_edge_rate(self) -> None:
        total = self.total_edge_rate_hz()
        if total > self.edge_rate_limit_hz:
            left, right = self.edge_rate_hz("left"), self.edge_rate_hz("right")
            raise ValueError(
                f"motors: at max_rpm = {self.max_rpm:g} the encoders would produce "
                f"{total:.0f} edges/s (left {left:.0f} + right {right:.0f}; each wheel "
                "counts_per_rev x edges per pulse (2 single-channel, 4 quadrature) "
                "x max_rpm / 60), "
                f"over edge_rate_limit_hz = {self.edge_rate_limit_hz:g}: RPi.GPIO runs every edge "
                "callback on one thread and drops or delays edges past that. Lower "
                'counts_per_rev or max_rpm, or use driver = "serial" (a microcontroller '
                "counts the edges)"
            )
