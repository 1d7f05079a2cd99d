"""Small geometry for the synthetic camera: floor-plane footprints (robot frame, path
rectangle, distances, 2-D occlusion rays) and polygon clipping (near plane, image box).

Footprints are lists of (x, y) corners; in the camera's 2-D frame they are (forward, left).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from alpha_n_daemon.detection.training.synth_world import Obstacle

NEAR_M = 0.03  # near clipping plane (camera Z), metres
FIXED_SHIFT = 4  # fixed-point bits for cv2 polygon vertices (1/16 px)
FIXED_ONE = 1 << FIXED_SHIFT


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def clip_front_2d(
    pts: list[tuple[float, float]], closed: bool, near: float
) -> list[tuple[float, float]]:
    """Clip a polyline/polygon in the camera's (forward, left) plane to forward >= near."""
    if not closed:
        (f1, l1), (f2, l2) = pts
        if f1 < near and f2 < near:
            return []
        if f1 < near:
            a = (near - f1) / (f2 - f1)
            f1, l1 = near, l1 + a * (l2 - l1)
        elif f2 < near:
            a = (near - f2) / (f1 - f2)
            f2, l2 = near, l2 + a * (l1 - l2)
        return [(f1, l1), (f2, l2)]
    out: list[tuple[float, float]] = []
    n = len(pts)
    for i in range(n):
        p, q = pts[i], pts[(i + 1) % n]
        pin, qin = p[0] >= near, q[0] >= near
        if pin:
            out.append(p)
        if pin != qin:
            a = (near - p[0]) / (q[0] - p[0])
            out.append((near, p[1] + a * (q[1] - p[1])))
    return out


def ray_distance(pts: list[tuple[float, float]], closed: bool, theta: float) -> float:
    """Distance along the ray from the camera at angle `theta` to the first crossing of the
    footprint outline (inf if it misses)."""
    dx, dy = math.cos(theta), math.sin(theta)
    best = math.inf
    n = len(pts)
    for i in range(n if closed else n - 1):
        px, py = pts[i]
        qx, qy = pts[(i + 1) % n]
        ex, ey = qx - px, qy - py
        den = _cross(dx, dy, ex, ey)
        if abs(den) < 1e-12:
            continue
        t = _cross(px, py, ex, ey) / den
        s = _cross(px, py, dx, dy) / den
        if -1e-9 <= s <= 1 + 1e-9 and 0 < t < best:
            best = t
    return best


def convex_overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    """Separating-axis test for two small convex polygons."""
    for poly in (a, b):
        n = len(poly)
        for i in range(n):
            (px, py), (qx, qy) = poly[i], poly[(i + 1) % n]
            ax, ay = py - qy, qx - px  # edge normal
            pa = [ax * x + ay * y for x, y in a]
            pb = [ax * x + ay * y for x, y in b]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return False
    return True


def point_polygon_distance(poly: list[tuple[float, float]]) -> float:
    """Distance from the origin to a convex polygon (0 when the origin is inside)."""
    n = len(poly)
    signs = set()
    best = math.inf
    for i in range(n):
        (px, py), (qx, qy) = poly[i], poly[(i + 1) % n]
        ex, ey = qx - px, qy - py
        c = _cross(ex, ey, -px, -py)
        if c != 0.0:
            signs.add(c > 0)
        t = min(1.0, max(0.0, -(px * ex + py * ey) / max(1e-12, ex * ex + ey * ey)))
        best = min(best, math.hypot(px + t * ex, py + t * ey))
    return 0.0 if len(signs) <= 1 else best


def clip_near(pc: np.ndarray) -> np.ndarray | None:
    """Sutherland-Hodgman against camera Z >= NEAR_M."""
    out = []
    n = len(pc)
    for i in range(n):
        p, q = pc[i], pc[(i + 1) % n]
        pin, qin = p[2] >= NEAR_M, q[2] >= NEAR_M
        if pin:
            out.append(p)
        if pin != qin:
            a = (NEAR_M - p[2]) / (q[2] - p[2])
            out.append(p + a * (q - p))
    return np.array(out) if len(out) >= 3 else None


def clip_box(uv: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray | None:
    """Sutherland-Hodgman of a 2-D polygon against an axis-aligned box."""
    poly = [tuple(p) for p in uv]
    for axis, bound, keep_greater in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        out = []
        n = len(poly)
        for i in range(n):
            p, q = poly[i], poly[(i + 1) % n]
            pin = (p[axis] >= bound) if keep_greater else (p[axis] <= bound)
            qin = (q[axis] >= bound) if keep_greater else (q[axis] <= bound)
            if pin:
                out.append(p)
            if pin != qin:
                a = (bound - p[axis]) / (q[axis] - p[axis])
                out.append((p[0] + a * (q[0] - p[0]), p[1] + a * (q[1] - p[1])))
        poly = out
        if len(poly) < 3:
            return None
    return np.array(poly)


@lru_cache(maxsize=4096)
def footprint_cached(o: Obstacle) -> tuple[tuple[float, float], ...]:
    """`o.footprint()`, computed once per obstacle (they are immutable)."""
    return tuple(o.footprint())


def footprint_in_robot_frame(o: Obstacle, pose: Sequence[float]) -> list[tuple[float, float]]:
    """The obstacle's footprint corners in the robot frame (x forward, y left) at `pose`."""
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    out = []
    for x, y in footprint_cached(o):
        dx, dy = x - pose[0], y - pose[1]
        out.append((ch * dx + sh * dy, -sh * dx + ch * dy))
    return out


def path_rect(half_width_m: float, length_m: float) -> list[tuple[float, float]]:
    """The rectangle ahead of the robot (robot frame) that the path flags test against."""
    hw = half_width_m
    return [(0.0, -hw), (length_m, -hw), (length_m, hw), (0.0, hw)]


def in_path(
    o: Obstacle, pose: Sequence[float], half_width_m: float = 0.25, length_m: float = 3.0
) -> bool:
    """Does the obstacle's footprint overlap the rectangle the robot would sweep driving
    `length_m` straight ahead (2 `half_width_m` wide, from its reference point)?"""
    return convex_overlap(footprint_in_robot_frame(o, pose), path_rect(half_width_m, length_m))


def distance_to(o: Obstacle, pose: Sequence[float]) -> float:
    """Horizontal distance from the robot's reference point to the obstacle's footprint."""
    return point_polygon_distance(footprint_in_robot_frame(o, pose))


def to_robot(x: float, y: float, pose: Sequence[float]) -> tuple[float, float]:
    """World floor point -> robot frame (x forward, y left) for a robot at `pose`."""
    ch, sh = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = x - pose[0], y - pose[1]
    return ch * dx + sh * dy, -sh * dx + ch * dy

