"""Wheel speed control, pure (no asyncio, no hardware): RPM estimation, PID, stall detection.

The speed loop (tasks/motor.py) calls, per wheel and per period:
`RpmEstimator.update(counts, t, edge_interval_s)` -> measured RPM,
`WheelSpeedController.update(target_rpm, measured_rpm, dt)` -> duty,
`StallDetector.update(duty, counts, t)` -> stalled?
"""

from alpha_n_daemon.control.pid import StallDetector, WheelSpeedController
from alpha_n_daemon.control.rpm_estimator import RpmEstimator

__all__ = ["RpmEstimator", "StallDetector", "WheelSpeedController"]
