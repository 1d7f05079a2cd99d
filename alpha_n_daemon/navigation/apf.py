"""Artificial potential field: attraction to the waypoint, Khatib repulsion from obstacles.

The field is not used to steer directly (a pure APF robot stops in local minima and
oscillates in narrow passages); the local planner uses its direction as one DWA score term,
so DWA's admissibility test still decides what is safe. Two additions keep the field from
creating a dead end of its own:

* a *vortex* around one obstacle: once the planner has committed to passing an obstacle on
  one side, that obstacle's repulsion gets a tangential part turning the field around it on
  that side, so the force in front of a centred obstacle no longer points straight back
  (the symmetric local minimum);
* repulsion uses clearance (distance between the robot's and the obstacle's surfaces), so
  the field sees the robot's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from alpha_n_daemon.navigation.config import ApfConfig
from alpha_n_daemon.navigation.geometry import segment_offsets_mp


@dataclass(frozen=True, slots=True)
class Vortex:
    """Circulate the field around obstacle `index` (row of the obstacle array).

    side = +1: pass the obstacle keeping it on the robot's right (go round its left side as
    seen from the robot); -1: the other way.
    """

    index: int
    side: int


def attractive_force(
    points: np.ndarray, goal: np.ndarray, cfg: ApfConfig
) -> np.ndarray:
    """Pull towards the goal, (P, 2): quadratic well near it, constant magnitude further out."""
    diff = np.asarray(goal, dtype=float)[None, :] - points
    dist = np.hypot(diff[:, 0], diff[:, 1])
    scale = np.where(
        dist <= cfg.attraction_saturation_m,
        cfg.attraction_gain,
        cfg.attraction_gain * cfg.attraction_saturation_m / np.maximum(dist, 1e-12),
    )
    return diff * scale[:, None]


def _khatib(clear: np.ndarray, cfg: ApfConfig) -> np.ndarray:
    """Magnitude k (1/d - 1/d0) / d^2 for clearances d < d0, else 0."""
    d = np.maximum(clear, cfg.min_distance_m)
    mag = cfg.repulsion_gain * (1.0 / d - 1.0 / cfg.influence_distance_m) / (d * d)
    return np.where(clear < cfg.influence_distance_m, mag, 0.0)


def repulsive_force(
    points: np.ndarray,
    obstacles: np.ndarray,
    walls: np.ndarray,
    robot_radius_m: float,
    cfg: ApfConfig,
    vortex: Vortex | None = None,
) -> np.ndarray:
    """Push away from obstacles (N, >=3: x, y, radius) and wall segments (W, 2, 2): (P, 2)."""
    # Layout (N obstacles or W walls, P points): sums over the first axis are fast.
    fx = np.zeros(len(points))
    fy = np.zeros(len(points))
    px = np.ascontiguousarray(points[:, 0])
    py = np.ascontiguousarray(points[:, 1])
    if len(obstacles):
        dx = px[None, :] - obstacles[:, 0:1]
        dy = py[None, :] - obstacles[:, 1:2]
        dist = np.sqrt(dx * dx + dy * dy)
        mag = _khatib(dist - obstacles[:, 2:3] - robot_radius_m, cfg) / np.maximum(
            dist, 1e-12
        )
        ux, uy = dx * mag, dy * mag  # push along the outward unit vector
        if vortex is not None and cfg.vortex_gain > 0.0:
            # Rotating the outward push by -90 deg (clockwise) for side +1 makes the field
            # flow round the obstacle's left as seen when approaching it.
            i, k = vortex.index, vortex.side * cfg.vortex_gain
            tx, ty = k * uy[i], -k * ux[i]
            ux[i] += tx
            uy[i] += ty
        fx += np.add.reduce(ux, axis=0)
        fy += np.add.reduce(uy, axis=0)
    if len(walls):
        dx, dy = segment_offsets_mp(px, py, walls[:, 0, :], walls[:, 1, :])
        dist = np.sqrt(dx * dx + dy * dy)
        mag = _khatib(dist - robot_radius_m, cfg) / np.maximum(dist, 1e-12)
        fx += np.add.reduce(dx * mag, axis=0)
        fy += np.add.reduce(dy * mag, axis=0)
    return np.stack([fx, fy], axis=1)


def apf_force(
    points: np.ndarray,
    goal: np.ndarray,
    obstacles: np.ndarray,
    walls: np.ndarray,
    robot_radius_m: float,
    cfg: ApfConfig,
    vortex: Vortex | None = None,
) -> np.ndarray:
    """Total field (attraction + repulsion) at each point (P, 2)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return attractive_force(pts, goal, cfg) + repulsive_force(
        pts, obstacles, walls, robot_radius_m, cfg, vortex
    )
