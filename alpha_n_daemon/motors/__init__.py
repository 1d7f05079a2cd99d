"""The `[motors]` config section (drivers, wheel wiring, speed loop); see config.py."""

from alpha_n_daemon.motors.config import (
    MotorsConfig,
    SerialLinkConfig,
    SpeedLoopConfig,
    WheelConfig,
)

__all__ = ["MotorsConfig", "SerialLinkConfig", "SpeedLoopConfig", "WheelConfig"]
