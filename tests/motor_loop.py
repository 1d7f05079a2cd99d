"""A minimal real-time speed loop for driver tests: estimator + PID per wheel at a fixed rate.

It stands in for tasks/motor.py so the drivers can be tested closed-loop against their fakes
without asyncio: read_encoders -> RpmEstimator -> WheelSpeedController -> set_outputs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from alpha_n_daemon.control import RpmEstimator, StallDetector, WheelSpeedController
from alpha_n_daemon.drivers.base import MotorDriver
from alpha_n_daemon.motors.config import MotorsConfig


@dataclass(frozen=True)
class Tick:
    t: float  # seconds since the loop started
    measured: tuple[float, float]
    duty: tuple[float, float]
    true_rpm: tuple[float, float]
    stalled: tuple[bool, bool]


def run_speed_loop(
    driver: MotorDriver,
    cfg: MotorsConfig,
    target_rpm: Callable[[float], float],
    seconds: float,
    true_rpm: Callable[[int], float],
    on_tick: Callable[[float], None] | None = None,
) -> list[Tick]:
    """Run both wheels at `target_rpm(t)` for `seconds` at cfg.speed_loop.rate_hz.

    The estimator is fed the time the counts were taken: the loop's clock minus the driver's
    `sample_age_s` (serial: the telemetry's age; GPIO: 0).
    """
    loop = cfg.speed_loop
    period = 1.0 / loop.rate_hz
    estimators = [RpmEstimator(driver.counts_per_wheel_rev, loop.window_s) for _ in range(2)]
    controllers = [WheelSpeedController(loop, cfg.max_rpm) for _ in range(2)]
    stalls = [StallDetector(loop.stall_timeout_s, loop.stall_min_duty) for _ in range(2)]
    trace: list[Tick] = []
    start = time.monotonic()
    deadline = start
    while True:
        deadline += period
        time.sleep(max(0.0, deadline - time.monotonic()))
        now = time.monotonic()
        t = now - start
        if t >= seconds:
            break
        if on_tick is not None:
            on_tick(t)
        reading = driver.read_encoders()
        counts = (reading.left_counts, reading.right_counts)
        intervals = (reading.left_edge_interval_s, reading.right_edge_interval_s)
        sampled = now - getattr(driver, "sample_age_s", 0.0)
        measured = tuple(e.update(c, sampled, i) for e, c, i in zip(estimators, counts, intervals))
        duty = tuple(ctl.update(target_rpm(t), m, period) for ctl, m in zip(controllers, measured))
        stalled = tuple(s.update(d, c, now) for s, d, c in zip(stalls, duty, counts))
        driver.set_outputs(*duty)
        trace.append(Tick(t, measured, duty, (true_rpm(0), true_rpm(1)), stalled))  # type: ignore[arg-type]
    return trace


def hold_report(trace: list[Tick], start: float, end: float, target: float) -> dict[str, float]:
    """Statistics of the true wheel speed (both wheels) over [start, end).

    `worst_block` is the largest deviation of the speed averaged over 0.2 s blocks (about
    the distance the wheel covered per block): the measure of "holds the speed" that a
    single late scheduling of the test's threads cannot spoil; `fraction_within_5pct`
    counts single samples.
    """
    ticks = [tick for tick in trace if start <= tick.t < end]
    values = [rpm for tick in ticks for rpm in tick.true_rpm]
    estimates = [m for tick in ticks for m in tick.measured]
    blocks: dict[tuple[int, int], list[float]] = {}
    for tick in ticks:
        for wheel, rpm in enumerate(tick.true_rpm):
            blocks.setdefault((wheel, int((tick.t - start) / 0.2)), []).append(rpm)
    within = sum(abs(v - target) <= 0.05 * target for v in values)
    return {
        "samples": len(values),
        "mean": sum(values) / len(values),
        "estimate_mean": sum(estimates) / len(estimates),
        "fraction_within_5pct": within / len(values),
        "worst": max(abs(v - target) for v in values),
        "worst_block": max(abs(sum(b) / len(b) - target) for b in blocks.values()),
    }
