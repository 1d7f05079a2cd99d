"""Per-wheel speed controller (RPM in, duty out) and the stall detector.

The controller is a PID with feed-forward, shaped for a DC wheel motor behind an H-bridge:

- the target is rate-limited (`accel_rpm_per_s`) so a step command does not slip the wheels
  or saturate the output, and the error the PID sees stays small;
- feed-forward `kff * target / max_rpm` supplies most of the duty (duty is roughly
  proportional to no-load speed), leaving the PID to correct load and motor spread;
- the feedback does not compare the measurement with the ramped target itself but with
  that target passed through a first-order lag of `reference_lag_s` (a reference model of
  how fast the wheel plus the estimator can follow). Without it the wheel's normal lag
  behind a ramp reads as error, the integral gathers it during every acceleration and
  the speed overshoots by 10-25 % (measured on a 0.1 s wheel); with it the integral only
  sees what the feed-forward got wrong (two-degree-of-freedom control);
- the integral is kept in duty units and clamped to +-max_duty. While the output is
  saturated it does not integrate further into saturation (conditional integration), and
  what it gathered before saturating (say while the target ramped up against a blocked
  wheel) is bled back towards zero with time constant `tracking_time_s` (back-calculation,
  stopped at zero): feed-forward and proportional already ask for more than the motor can
  give, so a wheel held still for seconds recovers without a wound-up overshoot;
- the derivative acts on the measurement (no kick when the target changes) through a
  first-order low-pass, because encoder-derived RPM is noisy.
"""

from __future__ import annotations

import math

from alpha_n_daemon.motors.config import SpeedLoopConfig


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class WheelSpeedController:
    """Speed PID of one wheel; call `update` once per loop period."""

    def __init__(
        self, gains: SpeedLoopConfig, max_rpm: float, *, tracking_time_s: float = 0.1
    ) -> None:
        if not max_rpm > 0:
            raise ValueError(f"WheelSpeedController: max_rpm must be > 0, got {max_rpm}")
        if not tracking_time_s > 0:
            raise ValueError(
                f"WheelSpeedController: tracking_time_s must be > 0, got {tracking_time_s}"
            )
        self.gains = gains
        self.max_rpm = float(max_rpm)
        self.tracking_time_s = float(tracking_time_s)
        self._ramped = 0.0
        self._reference = 0.0  # ramped target through the reference-model lag, RPM
        self._integral = 0.0  # duty units
        self._d_filtered = 0.0  # filtered -d(measured)/dt, RPM/s
        self._last_measured: float | None = None
        self._output = 0.0

    # ------------------------------------------------------------------ state
    @property
    def ramped_target(self) -> float:
        """The acceleration-limited target the PID is tracking now, RPM."""
        return self._ramped

    @property
    def reference(self) -> float:
        """The reference-model speed the feedback compares the measurement with, RPM."""
        return self._reference

    @property
    def integral(self) -> float:
        """The integral term, duty units."""
        return self._integral

    @property
    def output(self) -> float:
        """The last duty returned."""
        return self._output

    def reset(self, ramped_target: float = 0.0) -> None:
        """Clear all state; the ramp restarts from `ramped_target` (e.g. the measured RPM)."""
        self._ramped = float(ramped_target)
        self._reference = float(ramped_target)
        self._integral = 0.0
        self._d_filtered = 0.0
        self._last_measured = None
        self._output = 0.0

    # ------------------------------------------------------------------ step
    def update(self, target_rpm: float, measured_rpm: float, dt: float) -> float:
        """Advance one period of `dt` seconds and return the duty in [-max_duty, max_duty].

        With the ramped target at exactly zero the output is zero and the integral cleared:
        a parked wheel coasts instead of holding a residual duty against nothing.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"WheelSpeedController: dt must be a positive number, got {dt}")
        if not (math.isfinite(target_rpm) and math.isfinite(measured_rpm)):
            raise ValueError(
                "WheelSpeedController: target and measured RPM must be finite, got "
                f"{target_rpm} and {measured_rpm}"
            )
        g = self.gains
        target = _clamp(target_rpm, self.max_rpm)
        step = g.accel_rpm_per_s * dt
        self._ramped += _clamp(target - self._ramped, step)
        self._reference += (self._ramped - self._reference) * dt / (g.reference_lag_s + dt)

        # Derivative on measurement, low-passed; the first sample has no history (no kick).
        if self._last_measured is not None:
            raw = -(measured_rpm - self._last_measured) / dt
            alpha = dt / (g.d_filter_s + dt)
            self._d_filtered += alpha * (raw - self._d_filtered)
        self._last_measured = measured_rpm

        if self._ramped == 0.0 and target == 0.0:
            self._integral = 0.0
            self._reference = 0.0
            self._output = 0.0
            return 0.0

        error = self._reference - measured_rpm
        feed_forward = g.kff * self._ramped / self.max_rpm
        proportional = g.kp * error
        derivative = g.kd * self._d_filtered
        unsaturated = feed_forward + proportional + self._integral + derivative

        saturated_high = unsaturated >= g.max_duty and error > 0
        saturated_low = unsaturated <= -g.max_duty and error < 0
        if saturated_high or saturated_low:
            # Conditional integration (no further wind-up) plus back-calculation: bleed the
            # integral by a fraction of the excess, never past zero.
            excess = unsaturated - _clamp(unsaturated, g.max_duty)
            bled = self._integral - excess * min(1.0, dt / self.tracking_time_s)
            if self._integral > 0:
                self._integral = max(0.0, bled)
            elif self._integral < 0:
                self._integral = min(0.0, bled)
        else:
            self._integral = _clamp(self._integral + g.ki * error * dt, g.max_duty)

        duty = feed_forward + proportional + self._integral + derivative
        self._output = _clamp(duty, g.max_duty)
        return self._output


class StallDetector:
    """A wheel driven with |duty| >= min_duty whose count has not moved for stall_timeout_s.

    The timer starts at the later of "duty reached min_duty" and "count last changed", so a
    wheel that was just commanded is given the full timeout to start turning.
    """

    def __init__(self, stall_timeout_s: float, min_duty: float) -> None:
        if not stall_timeout_s > 0:
            raise ValueError(f"StallDetector: stall_timeout_s must be > 0, got {stall_timeout_s}")
        if not 0 < min_duty <= 1:
            raise ValueError(f"StallDetector: min_duty must be in (0, 1], got {min_duty}")
        self.stall_timeout_s = float(stall_timeout_s)
        self.min_duty = float(min_duty)
        self._since: float | None = None  # start of the current "driven and still" interval
        self._last_counts: int | None = None
        self._stalled = False

    @property
    def stalled(self) -> bool:
        """The result of the last update()."""
        return self._stalled

    def reset(self) -> None:
        """Forget the timer (after a fault was handled)."""
        self._since = None
        self._last_counts = None
        self._stalled = False

    def update(self, duty: float, counts: int, t: float) -> bool:
        """Feed the commanded duty and the wheel's count at time `t`; True while stalled."""
        moved = self._last_counts is not None and counts != self._last_counts
        self._last_counts = counts
        if abs(duty) < self.min_duty:
            self._since = None
        elif moved or self._since is None:
            self._since = t
        self._stalled = self._since is not None and t - self._since >= self.stall_timeout_s
        return self._stalled
