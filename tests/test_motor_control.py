"""Speed-control library: estimator on known tick streams, PID on a first-order plant,
anti-windup, ramp, derivative, stall detector. Pure code, virtual time."""

from __future__ import annotations

import math

import pytest

from alpha_n_daemon.control import RpmEstimator, StallDetector, WheelSpeedController
from alpha_n_daemon.motors.config import SpeedLoopConfig

CPR = 40.0  # decoded counts per wheel revolution (20-slot disc, both edges)
DT = 0.02  # 50 Hz loop


def ticks(rpm: float, t: float) -> int:
    """Counts of an ideal encoder turning at constant `rpm` since t = 0."""
    return math.floor(rpm / 60.0 * CPR * t + 1e-9) if rpm >= 0 else -math.floor(
        -rpm / 60.0 * CPR * t + 1e-9
    )


# --------------------------------------------------------------------------- estimator


@pytest.mark.parametrize("rpm", [150.0, -150.0, 290.0])
def test_window_estimate_matches_constant_speed(rpm: float) -> None:
    est = RpmEstimator(CPR, window_s=0.1)
    values = []
    for k in range(60):
        t = k * DT
        values.append(est.update(ticks(rpm, t), t))
    steady = values[10:]  # window full
    one_count = 60.0 / (0.1 * CPR)  # quantisation of one count in the window, RPM
    assert all(abs(v - rpm) <= one_count + 1e-9 for v in steady)
    assert sum(steady) / len(steady) == pytest.approx(rpm, rel=0.02)
    assert all(math.copysign(1, v) == math.copysign(1, rpm) for v in steady)


def test_low_speed_uses_edge_interval() -> None:
    # 6 RPM at 40 counts/rev: one edge every 0.25 s, so a 0.1 s window sees 0 or 1 counts.
    est = RpmEstimator(CPR, window_s=0.1)
    interval = 60.0 / (6.0 * CPR)
    values = []
    for k in range(100):
        t = k * DT
        counts = ticks(6.0, t)
        values.append(est.update(counts, t, interval if counts >= 2 else None))
    late = values[40:]
    assert all(v == pytest.approx(6.0) for v in late)

    back = RpmEstimator(CPR, window_s=0.1)
    for k in range(100):
        t = k * DT
        last = back.update(ticks(-6.0, t), t, interval)
    assert last == pytest.approx(-6.0)


def test_interval_estimate_decays_to_zero_without_edges() -> None:
    est = RpmEstimator(CPR, window_s=0.1, stop_after_s=0.5)
    interval = 0.1  # 15 RPM
    counts, t = 0, 0.0
    for k in range(50):  # edges every 0.1 s until t = 1.0
        t = k * DT
        counts = int(t / interval + 1e-9)
        est.update(counts, t, interval)
    last_edge_t = t - (t % interval)
    assert est.rpm == pytest.approx(15.0)
    previous = est.rpm
    for k in range(50, 100):  # the wheel stops: no more edges, the driver repeats the interval
        t = k * DT
        value = est.update(counts, t, interval)
        assert value <= previous + 1e-12
        elapsed = t - last_edge_t
        # never faster than the overdue edge allows
        assert value <= 60.0 / (max(elapsed, interval) * CPR) + 1e-9
        if elapsed >= 0.5 + 1e-9:
            assert value == 0.0
        previous = value
    assert est.rpm == 0.0


def test_window_without_interval_reaches_zero_after_window() -> None:
    est = RpmEstimator(CPR, window_s=0.1)
    for k in range(20):
        est.update(ticks(150.0, k * DT), k * DT)
    frozen = ticks(150.0, 19 * DT)
    for k in range(20, 27):
        value = est.update(frozen, k * DT)
    assert value == 0.0


def test_estimator_reset_and_time_checks() -> None:
    est = RpmEstimator(CPR)
    est.update(0, 0.0)
    est.update(10, 0.05)
    assert est.rpm != 0.0
    before = est.rpm
    assert est.update(999, 0.01) == before  # a timestamp from the past is ignored
    assert est.update(999, 0.05) == before
    assert est.update(12, 0.07) == pytest.approx(12 / 0.07 * 60 / CPR)  # 999 never counted
    est.reset()
    assert est.rpm == 0.0
    assert est.update(1000, 5.0) == 0.0  # first sample after reset: no speed yet
    with pytest.raises(ValueError, match="counts_per_rev"):
        RpmEstimator(0)


# --------------------------------------------------------------------------- PID


class FirstOrderWheel:
    """Plant: tau * drpm/dt = gain * duty - rpm - load_rpm; counts integrated from rpm."""

    def __init__(self, gain: float = 340.0, tau: float = 0.1) -> None:
        self.gain, self.tau = gain, tau
        self.rpm = 0.0
        self.revs = 0.0
        self.load_rpm = 0.0
        self.held = False

    def step(self, duty: float, dt: float, substeps: int = 20) -> None:
        h = dt / substeps
        for _ in range(substeps):
            if self.held:
                self.rpm = 0.0
            else:
                self.rpm += h * (self.gain * duty - self.rpm - self.load_rpm) / self.tau
            self.revs += self.rpm / 60.0 * h

    @property
    def counts(self) -> int:
        return math.floor(self.revs * CPR)


def run_loop(
    ctrl: WheelSpeedController,
    plant: FirstOrderWheel,
    target: float,
    seconds: float,
    t0: float = 0.0,
    est: RpmEstimator | None = None,
) -> list[tuple[float, float, float]]:
    """(t, true rpm, duty) per period; the controller sees the encoder-based estimate."""
    est = est or RpmEstimator(CPR, 0.1)
    trace = []
    n = round(seconds / DT)
    for k in range(n):
        t = t0 + k * DT
        measured = est.update(plant.counts, t)
        duty = ctrl.update(target, measured, DT)
        plant.step(duty, DT)
        trace.append((t, plant.rpm, duty))
    return trace


def test_pid_settles_and_rejects_load_step() -> None:
    gains = SpeedLoopConfig()
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    plant = FirstOrderWheel()
    est = RpmEstimator(CPR, gains.window_s)
    settle = run_loop(ctrl, plant, 200.0, 2.0, est=est)
    # the plant's gain (340 RPM at full duty) is not max_rpm: the feed-forward alone would
    # settle 13 % high, so this also checks the feedback corrects a wrong feed-forward
    assert max(rpm for _, rpm, _ in settle) < 1.05 * 200.0
    tail = [rpm for t, rpm, _ in settle if t >= 1.5]
    assert all(abs(rpm - 200.0) <= 0.05 * 200.0 for rpm in tail)
    assert sum(tail) / len(tail) == pytest.approx(200.0, rel=0.02)

    before = ctrl.integral
    plant.load_rpm = 60.0  # a load that costs 60 RPM at constant duty
    after = run_loop(ctrl, plant, 200.0, 2.0, t0=2.0, est=est)
    tail = [rpm for t, rpm, _ in after if t >= 3.2]
    assert all(abs(rpm - 200.0) <= 0.05 * 200.0 for rpm in tail)
    # the integral took over the load: 60 RPM / 340 RPM per duty
    assert ctrl.integral - before == pytest.approx(60.0 / 340.0, rel=0.1)


def test_without_integral_a_load_leaves_an_offset() -> None:
    # The counterpart of the test above: it is the integral that removes the offset.
    gains = SpeedLoopConfig(ki=0.0)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    plant = FirstOrderWheel()
    plant.load_rpm = 60.0
    trace = run_loop(ctrl, plant, 200.0, 3.0)
    assert trace[-1][1] < 0.94 * 200.0  # proportional alone: about 8 % low


def test_reference_model_prevents_ramp_overshoot() -> None:
    # Tracking the bare ramped target, the wheel's lag during the ramp winds the integral up.
    peaks = {}
    for lag in (0.0, 0.15):
        ctrl = WheelSpeedController(SpeedLoopConfig(reference_lag_s=lag), max_rpm=300.0)
        trace = run_loop(ctrl, FirstOrderWheel(gain=300.0), 200.0, 2.0)
        peaks[lag] = max(rpm for _, rpm, _ in trace)
    assert peaks[0.0] > 1.1 * 200.0
    assert peaks[0.15] < 1.03 * 200.0


def test_anti_windup_bounds_integral_and_overshoot() -> None:
    gains = SpeedLoopConfig(max_duty=0.8)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    plant = FirstOrderWheel()
    plant.held = True  # wheel blocked for 5 s with a 200 RPM target
    est = RpmEstimator(CPR, gains.window_s)
    held = run_loop(ctrl, plant, 200.0, 5.0, est=est)
    assert all(abs(duty) <= 0.8 + 1e-12 for _, _, duty in held)
    assert held[-1][2] == pytest.approx(0.8)
    assert abs(ctrl.integral) <= 0.8 + 1e-12
    # Released: an integral wound up to its +-max_duty clamp (5 s x ki x 200 RPM would be
    # 20 duty) would hold the output saturated, 0.8 x 340 = 272 RPM, until it discharged.
    # Bled to zero, the release is an unramped step: some overshoot, quickly gone.
    assert ctrl.integral == 0.0
    plant.held = False
    released = run_loop(ctrl, plant, 200.0, 2.0, t0=5.0, est=est)
    peak = max(rpm for _, rpm, _ in released)
    assert peak < 1.2 * 200.0
    assert abs(released[-1][1] - 200.0) <= 0.05 * 200.0


def test_target_ramp_limits_acceleration() -> None:
    gains = SpeedLoopConfig(accel_rpm_per_s=600.0)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    ramped = []
    for _ in range(30):
        ctrl.update(300.0, 0.0, DT)
        ramped.append(ctrl.ramped_target)
    assert ramped[0] == pytest.approx(12.0)
    assert all(b - a == pytest.approx(12.0) for a, b in zip(ramped, ramped[1:25]))
    assert ramped[-1] == 300.0
    for _ in range(10):  # reversing ramps down through zero at the same rate
        ctrl.update(-300.0, 0.0, DT)
    assert ctrl.ramped_target == pytest.approx(300.0 - 10 * 12.0)
    ctrl.update(5000.0, 0.0, DT)  # the target is clamped to max_rpm
    for _ in range(100):
        ctrl.update(5000.0, 0.0, DT)
    assert ctrl.ramped_target == 300.0


def test_output_clamped_and_zero_target_parks() -> None:
    gains = SpeedLoopConfig(max_duty=0.6, kp=0.05)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    for _ in range(40):
        duty = ctrl.update(300.0, 0.0, DT)
    assert duty == 0.6
    for _ in range(40):
        duty = ctrl.update(-300.0, 0.0, DT)
    assert duty == -0.6
    ctrl.reset()
    assert ctrl.update(0.0, 12.0, DT) == 0.0  # parked: coasting, no fight
    assert ctrl.integral == 0.0
    with pytest.raises(ValueError, match="dt"):
        ctrl.update(10.0, 0.0, 0.0)


def test_feed_forward_alone() -> None:
    gains = SpeedLoopConfig(kp=0.0, ki=0.0, kd=0.0, kff=1.0, accel_rpm_per_s=1e6)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    assert ctrl.update(150.0, 0.0, DT) == pytest.approx(0.5)


def test_derivative_on_measurement_with_filter() -> None:
    gains = SpeedLoopConfig(kp=0.0, ki=0.0, kff=0.0, kd=0.001, d_filter_s=0.02)
    ctrl = WheelSpeedController(gains, max_rpm=300.0)
    ctrl.update(100.0, 50.0, DT)
    # target step, measurement unchanged: no derivative kick
    assert ctrl.update(250.0, 50.0, DT) == 0.0
    # measurement rises by 10 RPM in one period: raw derivative -500 RPM/s, filtered by
    # alpha = dt / (tau + dt) = 0.5
    duty = ctrl.update(250.0, 60.0, DT)
    assert duty == pytest.approx(0.001 * 0.5 * -500.0)


# --------------------------------------------------------------------------- stall


def test_stall_detector() -> None:
    det = StallDetector(stall_timeout_s=0.5, min_duty=0.3)
    # driven and turning: never stalled
    for k in range(50):
        assert not det.update(0.6, k, k * DT)
    # count stops changing at t = 1.0 (last change seen at k = 49, t = 0.98)
    fired_at = None
    for k in range(50, 100):
        if det.update(0.6, 49, k * DT) and fired_at is None:
            fired_at = k * DT
    assert fired_at == pytest.approx(0.98 + 0.5)
    # a count change clears it
    assert not det.update(0.6, 50, 2.0)


def test_stall_detector_ignores_low_duty_and_restarts_timer() -> None:
    det = StallDetector(stall_timeout_s=0.5, min_duty=0.3)
    for k in range(100):
        assert not det.update(0.2, 0, k * DT)  # below min_duty: a still wheel is fine
    # duty raised at t = 2.0: it gets the whole timeout to start turning
    assert not det.update(0.5, 0, 2.0)
    assert not det.update(-0.5, 0, 2.48)
    assert det.update(-0.5, 0, 2.5)
    det.reset()
    assert not det.stalled
