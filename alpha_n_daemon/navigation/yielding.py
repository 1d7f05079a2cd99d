"""Giving way to people (moving obstacles) who will cross the robot's way.

DWA with predicted obstacle motion avoids collisions within its short horizon, but on its
own it tends to dodge *ahead* of a crossing person, into the direction they walk, and then
be chased. Polite and safer: when a mover's straight-line path will cut across the robot's
way to the waypoint within `yield_horizon_s`, cap the speed so that the robot can stop
before the strip the mover sweeps; DWA still picks the motion under that cap. Once the
robot's front is already in the strip it is not stopped there (that is where it would be
walked into): the cap is lifted and DWA's admissibility alone keeps it clear.
"""

from __future__ import annotations

import math

import numpy as np

from alpha_n_daemon.navigation.config import AvoidanceConfig

#: movers slower than this are treated as static
MOVING_SPEED_MPS = 0.15


def yield_speed_cap(
    p: tuple[float, float],
    goal: tuple[float, float],
    obstacles: np.ndarray,
    cfg: AvoidanceConfig,
) -> float | None:
    """Highest forward speed that still stops before every crossing mover's strip, or None.

    obstacles: (N, 5) [x, y, r, vx, vy]. The way is the segment from p to the goal.
    """
    if not len(obstacles):
        return None
    px, py = p
    gx, gy = goal
    dist = math.hypot(gx - px, gy - py)
    if dist < 1e-9:
        return None
    ux, uy = (gx - px) / dist, (gy - py) / dist
    speed = np.hypot(obstacles[:, 3], obstacles[:, 4])
    cap: float | None = None
    for i in np.flatnonzero(speed >= MOVING_SPEED_MPS):
        ox, oy, r, vx, vy = obstacles[i]
        along = (ox - px) * ux + (oy - py) * uy
        lat = ux * (oy - py) - uy * (ox - px)  # > 0: mover left of the way
        v_along = ux * vx + uy * vy
        v_lat = ux * vy - uy * vx
        if abs(v_lat) < 0.5 * speed[i]:
            continue  # walking along the way, not across it: DWA follows or passes
        band = r + cfg.keep_out_m + cfg.yield_buffer_m
        t_a, t_b = sorted(((-band - lat) / v_lat, (band - lat) / v_lat))
        if t_b <= 0.0 or t_a > cfg.yield_horizon_s:
            continue  # already across, or too far off in time
        t_a = max(t_a, 0.0)
        # along-way extent of the strip the mover sweeps while inside the band
        cross_lo = min(along + v_along * t_a, along + v_along * t_b) - r
        if cross_lo > dist + r or cross_lo + 2.0 * r < 0.0:
            continue  # crossing beyond the waypoint or behind the robot
        stop_at = cross_lo - cfg.keep_out_m - cfg.yield_buffer_m
        if stop_at < -0.05:
            continue  # already in the strip: do not stop inside it
        v = math.sqrt(2.0 * cfg.max_accel_mps2 * max(stop_at, 0.0))
        cap = v if cap is None else min(cap, v)
    return cap
