"""The relocation scan (paper abstract and section 4): when the robot has lost its place, it
sweeps its RFID antenna over the floor with the wheels at >= 200 RPM until it reads a tag.

The sweep is an Archimedean spiral around the point where the tag should be: it starts as a
spin in place and widens by `spacing_m` per turn (about the antenna's reading width, so the
sweeps leave no gaps), up to `max_radius_m` (the corridor's free half-width), then narrows
again, and so on. The robot pursues a point running ahead of it on the spiral (pure
pursuit on the odometry pose, so the spiral stays centred where it should be), with the
wheel speeds scaled so the faster wheel turns at the scan RPM. The speed loop holds both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: how far round the spiral the pursued point runs ahead of the robot
LEAD_ANGLE_RAD = 0.8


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

    def wheel_rpm(self, pose_xy_theta: tuple[float, float, float],
                  centre: tuple[float, float], elapsed_s: float) -> tuple[float, float]:
        """(left, right) RPM to sweep counter-clockwise round `centre` on the spiral."""
        x, y, theta = pose_xy_theta
        radius = self.radius_at(elapsed_s)
        polar = math.atan2(y - centre[1], x - centre[0])
        lead = LEAD_ANGLE_RAD if radius > self.spacing_m else math.pi / 2
        tx = centre[0] + radius * math.cos(polar + lead)
        ty = centre[1] + radius * math.sin(polar + lead)
        distance = math.hypot(tx - x, ty - y)
        half = self.track_width_m / 2
        if distance < 1e-3:
            return -self.scan_rpm, self.scan_rpm  # at the target point: spin
        alpha = math.atan2(ty - y, tx - x) - theta
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        curvature = 2.0 * math.sin(alpha) / distance  # pure pursuit
        # (v - w h, v + w h) with w = v k, scaled so the faster wheel runs at scan_rpm
        left, right = 1.0 - curvature * half, 1.0 + curvature * half
        scale = self.scan_rpm / max(abs(left), abs(right))
        return left * scale, right * scale
