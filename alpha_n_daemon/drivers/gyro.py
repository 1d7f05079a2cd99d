"""The yaw-rate gyro interface (an optional sensor: the robot works without one).

An implementation MUST override `read_rate_z`; it MAY override `close`. A driver reports
the rate about the vertical axis, counter-clockwise positive seen from above, in rad/s,
with whatever bias and scale error its chip has: the pose filter estimates both.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


class Gyro(ABC):
    @abstractmethod
    def read_rate_z(self) -> float:
        """The yaw rate now, rad/s (CCW positive). Raises DriverError if the chip fails."""

    def close(self) -> None:  # noqa: B027 (optional hook: the default does nothing)
        """Release the bus; the default does nothing."""
