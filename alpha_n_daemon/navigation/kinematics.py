"""Differential-drive kinematics: body twist <-> wheel speeds, and the unicycle model.

Conventions (map frame): x east, y north, heading counter-clockwise from east (radians);
v forward (m/s), omega counter-clockwise (rad/s); positive wheel RPM drives that wheel
forward.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

_Angle = TypeVar("_Angle", float, np.ndarray)


def wheel_rpm_from_twist(
    v: float, omega: float, wheel_diameter_m: float, track_width_m: float
) -> tuple[float, float]:
    """(left_rpm, right_rpm) that make the robot move at forward speed v and yaw rate omega.

    Each wheel's rim speed is v -/+ omega * track/2 (left slower on a left turn); one wheel
    revolution moves its rim pi * diameter.
    """
    _check_geometry(wheel_diameter_m, track_width_m)
    half = 0.5 * track_width_m
    per_rev = math.pi * wheel_diameter_m
    left = (v - omega * half) / per_rev * 60.0
    right = (v + omega * half) / per_rev * 60.0
    return left, right


def twist_from_wheel_rpm(
    left_rpm: float, right_rpm: float, wheel_diameter_m: float, track_width_m: float
) -> tuple[float, float]:
    """(v, omega) produced by the given wheel speeds: the inverse of wheel_rpm_from_twist."""
    _check_geometry(wheel_diameter_m, track_width_m)
    per_rev = math.pi * wheel_diameter_m
    vl = left_rpm / 60.0 * per_rev
    vr = right_rpm / 60.0 * per_rev
    return 0.5 * (vl + vr), (vr - vl) / track_width_m


def _check_geometry(wheel_diameter_m: float, track_width_m: float) -> None:
    if not wheel_diameter_m > 0.0:
        raise ValueError(f"wheel_diameter_m must be > 0, got {wheel_diameter_m}")
    if not track_width_m > 0.0:
        raise ValueError(f"track_width_m must be > 0, got {track_width_m}")


def wrap_angle(a: _Angle) -> _Angle:
    """Angle(s) wrapped into [-pi, pi); works on floats and numpy arrays alike."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def unicycle_arcs(
    x0: float, y0: float, th0: float, v: np.ndarray, w: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses after driving each constant (v[k], w[k]) for each time t[s]: arrays (K, S).

    Exact integration (circular arcs), so the rollout and a simulation stepping with the
    same commands agree to rounding; straight lines where |w| is tiny.
    """
    v = np.asarray(v, dtype=float)[:, None]
    w = np.asarray(w, dtype=float)[:, None]
    t = np.asarray(t, dtype=float)[None, :]
    th = th0 + w * t
    straight = np.abs(w) < 1e-9
    w_safe = np.where(straight, 1.0, w)
    s0, c0 = math.sin(th0), math.cos(th0)
    sin_th, cos_th = np.sin(th), np.cos(th)
    r = v / w_safe
    x_arc = x0 + r * (sin_th - s0)
    y_arc = y0 - r * (cos_th - c0)
    x_line = x0 + v * t * c0
    y_line = y0 + v * t * s0
    x = np.where(straight, x_line, x_arc)
    y = np.where(straight, y_line, y_arc)
    return x, y, th


def integrate_pose(
    pose: tuple[float, float, float], v: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """The pose after driving (v, omega) for dt seconds (exact arc)."""
    x, y, th = pose
    if abs(omega) < 1e-9:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th1 = th + omega * dt
    r = v / omega
    return (
        x + r * (math.sin(th1) - math.sin(th)),
        y - r * (math.cos(th1) - math.cos(th)),
        float(wrap_angle(th1)),
    )
