"""The relocation scan (paper abstract and section 4): when the robot has lost its place, it
sweeps its RFID antenna over the floor with the wheels at >= 200 RPM until it reads a tag.

The sweep is an Archimedean spiral around the point where the robot is: it starts as a spin
in place and widens by `spacing_m` per turn (about the antenna's reading width, so the
sweeps leave no gaps), up to `max_radius_m` (the corridor's free half-width), then narrows
again, and so on. It is driven open-loop by wheel speeds: the outer wheel runs at the scan
RPM, the inner one at the speed that gives the spiral's current radius of curvature. The
speed loop holds both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SpiralScan:
    scan_rpm: float  # outer wheel speed (>= 200 RPM, validated in the config)
    wheel_diameter_m: float
    track_width_m: float
    spacing_m: float  # radial growth per turn
    max_radius_m: float

    @property
    def rim_speed_mps(self) -> float:
        return self.scan_rpm / 60.0 * math.pi * self.wheel_diameter_m

    def radius_at(self, elapsed_s: float) -> float:
        """Spiral radius after `elapsed_s` of scanning: r = sqrt(2 b s) with b = spacing/2pi
        and s the outer wheel's path, folded back and forth between 0 and max_radius_m."""
        b = self.spacing_m / (2 * math.pi)
        cycle = self.max_radius_m ** 2 / (2 * b)  # path length of one outward sweep
        phase = (self.rim_speed_mps * elapsed_s) % (2 * cycle)
        s = phase if phase <= cycle else 2 * cycle - phase
        return math.sqrt(2 * b * s)

    def wheel_rpm(self, elapsed_s: float) -> tuple[float, float]:
        """(left, right) RPM turning counter-clockwise on the current radius."""
        radius = self.radius_at(elapsed_s)
        half = self.track_width_m / 2
        inner = self.scan_rpm * (radius - half) / (radius + half)  # negative: spin
        return inner, self.scan_rpm
