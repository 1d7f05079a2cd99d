"""Free space of the corridor map, and vectorised point-segment distances.

Model (chosen because it is exact and cheap): free space is the union of one rectangle per
corridor. A corridor from node A to node B of width w is the rectangle around the centre line
A-B, w wide, extended by w/2 past both nodes. The extension is what makes junctions work: on
a grid every node then sits in a w x w square shared by all its corridors, so an L, T or +
junction is exactly the union of the corridor rectangles, with no wall across the turn; a
node with one corridor (a dead end) gets a wall w/2 behind it.

Walls are the boundary of that union: every edge of every rectangle, minus the parts that
lie strictly inside another rectangle (a point of one rectangle's edge is on the union's
boundary exactly when no other rectangle contains it in its interior). The distance from a
free point to the nearest wall segment is therefore the exact distance to the boundary of
free space, i.e. the clearance; `clearance()` is signed (negative outside free space).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

_EPS = 1e-9


@dataclass(frozen=True, slots=True)
class CorridorSpec:
    """A straight corridor: centre line from a to b (map frame, metres) and its width."""

    a: tuple[float, float]
    b: tuple[float, float]
    width_m: float


CorridorLike = (
    CorridorSpec
    | tuple[Sequence[float], Sequence[float]]
    | tuple[Sequence[float], Sequence[float], float]
)


def point_segment_offsets(
    points: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """Vectors from the nearest point of each segment to each point: shape (P, M, 2).

    points (P, 2); segments from a[m] to b[m], each (M, 2). Degenerate segments (a == b)
    are points.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    dx, dy = segment_offsets_mp(pts[:, 0], pts[:, 1], a, b)
    return np.stack([dx.T, dy.T], axis=-1)


def point_segment_distances(
    points: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """Euclidean distance from each point (P, 2) to each segment a[m]-b[m]: shape (P, M)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    dx, dy = segment_offsets_mp(pts[:, 0], pts[:, 1], a, b)
    return np.sqrt(dx * dx + dy * dy).T


def segment_offsets_mp(
    px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x and y of the nearest-point-to-point vectors, laid out (M segments, P points).

    Segments first and component-wise on purpose: reductions over segments then run along
    axis 0, which numpy vectorises across the points, instead of a short trailing axis,
    which it does row by row (about 10x slower at the planner's sizes).
    """
    px = np.ascontiguousarray(px, dtype=float)[None, :]
    py = np.ascontiguousarray(py, dtype=float)[None, :]
    ax, ay = a[:, 0:1], a[:, 1:2]
    abx, aby = b[:, 0:1] - ax, b[:, 1:2] - ay
    len2 = abx * abx + aby * aby
    inv = np.where(len2 > _EPS, 1.0 / np.where(len2 > _EPS, len2, 1.0), 0.0)
    apx = px - ax
    apy = py - ay
    t = np.clip((apx * abx + apy * aby) * inv, 0.0, 1.0)
    return apx - t * abx, apy - t * aby


class FreeSpace:
    """A union of oriented rectangles plus the wall segments bounding it.

    Build it with `from_corridors` (or `unbounded()` for open space with no walls). Query it
    with `contains`, `wall_distance`, `clearance`; crop it around the robot with `local`
    before evaluating many points.
    """

    def __init__(
        self,
        centers: np.ndarray,
        axes: np.ndarray,
        half_lengths: np.ndarray,
        half_widths: np.ndarray,
        walls: np.ndarray | None = None,
        *,
        bounded: bool = True,
    ) -> None:
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 2)
        self.axes = np.asarray(axes, dtype=float).reshape(-1, 2)
        self.half_lengths = np.asarray(half_lengths, dtype=float).reshape(-1)
        self.half_widths = np.asarray(half_widths, dtype=float).reshape(-1)
        n = len(self.centers)
        if not (len(self.axes) == len(self.half_lengths) == len(self.half_widths) == n):
            raise ValueError(
                "FreeSpace: centers, axes, half_lengths, half_widths differ in length"
            )
        self.normals = np.stack([-self.axes[:, 1], self.axes[:, 0]], axis=1)
        self.bounded = bounded
        if walls is None:
            walls = _union_boundary(
                self.centers, self.axes, self.half_lengths, self.half_widths
            )
        self.walls = np.asarray(walls, dtype=float).reshape(-1, 2, 2)
        self._wa = np.ascontiguousarray(self.walls[:, 0, :])
        self._wb = np.ascontiguousarray(self.walls[:, 1, :])
        self._reach = np.hypot(self.half_lengths, self.half_widths)  # centre to corner

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_corridors(
        cls, corridors: Iterable[CorridorLike], default_width_m: float = 1.2
    ) -> FreeSpace:
        """Free space of the given corridors (centre line end points + width)."""
        centers, axes, hl, hw = [], [], [], []
        for i, c in enumerate(corridors):
            spec = _as_spec(c, default_width_m)
            a = np.asarray(spec.a, dtype=float)
            b = np.asarray(spec.b, dtype=float)
            length = float(np.hypot(*(b - a)))
            if not np.all(np.isfinite(np.concatenate([a, b]))):
                raise ValueError(
                    f"corridor {i}: end points must be finite, got {spec.a}, {spec.b}"
                )
            if length < 1e-6:
                raise ValueError(
                    f"corridor {i}: end points {spec.a} and {spec.b} coincide"
                )
            if not spec.width_m > 0.0:
                raise ValueError(
                    f"corridor {i}: width_m must be > 0, got {spec.width_m}"
                )
            centers.append(0.5 * (a + b))
            axes.append((b - a) / length)
            half_w = 0.5 * spec.width_m
            hl.append(0.5 * length + half_w)  # extended by w/2 past each node
            hw.append(half_w)
        if not centers:
            raise ValueError("FreeSpace.from_corridors: no corridors given")
        return cls(np.array(centers), np.array(axes), np.array(hl), np.array(hw))

    @classmethod
    def unbounded(cls) -> FreeSpace:
        """Open space: every point is free, there are no walls."""
        empty = np.zeros((0, 2))
        return cls(
            empty, empty, np.zeros(0), np.zeros(0), np.zeros((0, 2, 2)), bounded=False
        )

    # ------------------------------------------------------------------ queries

    def _local_coords(
        self, px: np.ndarray, py: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates along each rectangle's axis and normal, laid out (R, P)."""
        dx = px[None, :] - self.centers[:, 0:1]
        dy = py[None, :] - self.centers[:, 1:2]
        s = dx * self.axes[:, 0:1] + dy * self.axes[:, 1:2]
        q = dx * self.normals[:, 0:1] + dy * self.normals[:, 1:2]
        return s, q

    def contains(self, points: np.ndarray) -> np.ndarray:
        """True where a point (..., 2) lies inside (or on the edge of) some rectangle."""
        pts = np.asarray(points, dtype=float)
        shape = pts.shape[:-1]
        if not self.bounded:
            return np.ones(shape, dtype=bool)
        if len(self.centers) == 0:
            return np.zeros(shape, dtype=bool)
        flat = pts.reshape(-1, 2)
        s, q = self._local_coords(
            np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1])
        )
        inside = (np.abs(s) <= self.half_lengths[:, None] + _EPS) & (
            np.abs(q) <= self.half_widths[:, None] + _EPS
        )
        return np.logical_or.reduce(inside, axis=0).reshape(shape)

    def wall_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (..., 2) to the nearest wall segment (inf: no walls)."""
        pts = np.asarray(points, dtype=float)
        shape = pts.shape[:-1]
        if len(self.walls) == 0:
            return np.full(shape, np.inf)
        flat = pts.reshape(-1, 2)
        dx, dy = segment_offsets_mp(flat[:, 0], flat[:, 1], self._wa, self._wb)
        d2 = np.minimum.reduce(dx * dx + dy * dy, axis=0)
        return np.sqrt(d2).reshape(shape)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the boundary of free space: > 0 inside, < 0 outside."""
        dist = self.wall_distance(points)
        if not self.bounded:
            return dist
        return np.where(self.contains(points), dist, -dist)

    def local(self, center: Sequence[float], radius: float) -> FreeSpace:
        """The part of this free space that matters within `radius` of `center`.

        Keeps every rectangle and wall segment that comes within `radius`; queries at points
        inside that disc give the same answers as on the whole map for any distance up to
        the distance to the disc's edge. Cheap (no wall recomputation): meant to be called
        every control period around the robot.
        """
        cx, cy = float(center[0]), float(center[1])
        keep_r = (
            np.hypot(self.centers[:, 0] - cx, self.centers[:, 1] - cy)
            <= radius + self._reach
        )
        if len(self.walls):
            dx, dy = segment_offsets_mp(
                np.array([cx]), np.array([cy]), self._wa, self._wb
            )
            keep_w = (dx[:, 0] ** 2 + dy[:, 0] ** 2) <= radius * radius
        else:
            keep_w = np.zeros(0, dtype=bool)
        sub = object.__new__(FreeSpace)
        sub.centers = self.centers[keep_r]
        sub.axes = self.axes[keep_r]
        sub.normals = self.normals[keep_r]
        sub.half_lengths = self.half_lengths[keep_r]
        sub.half_widths = self.half_widths[keep_r]
        sub._reach = self._reach[keep_r]
        sub.bounded = self.bounded
        sub.walls = self.walls[keep_w]
        sub._wa = self._wa[keep_w]
        sub._wb = self._wb[keep_w]
        return sub

    def rectangle_corners(self) -> np.ndarray:
        """Corners of each rectangle, (R, 4, 2), counter-clockwise (for plots and tests)."""
        u = self.axes * self.half_lengths[:, None]
        n = self.normals * self.half_widths[:, None]
        c = self.centers
        return np.stack([c - u - n, c + u - n, c + u + n, c - u + n], axis=1)


class _CorridorArc(Protocol):
    # read-only: planning.floor_map.Corridor is a frozen dataclass
    @property
    def from_id(self) -> str: ...

    @property
    def to_id(self) -> str: ...

    @property
    def width_m(self) -> float: ...


class FloorMapLike(Protocol):
    """What `free_space_from_floor_map` needs of planning.floor_map.FloorMap."""

    def corridors(self) -> Sequence[_CorridorArc]: ...

    def position_m(self, node_id: str) -> tuple[float, float]: ...


def free_space_from_floor_map(floor_map: FloorMapLike) -> FreeSpace:
    """The free space of a route-planning floor map: one rectangle per physical corridor,
    centre line between the two nodes' map positions, the corridor's width."""
    return FreeSpace.from_corridors(
        CorridorSpec(
            floor_map.position_m(c.from_id), floor_map.position_m(c.to_id), c.width_m
        )
        for c in floor_map.corridors()
    )


def _as_spec(c: CorridorLike, default_width_m: float) -> CorridorSpec:
    if isinstance(c, CorridorSpec):
        return c
    if len(c) == 2:
        a, b = c
        return CorridorSpec(
            (float(a[0]), float(a[1])), (float(b[0]), float(b[1])), default_width_m
        )
    if len(c) == 3:
        a, b, w = c
        return CorridorSpec(
            (float(a[0]), float(a[1])), (float(b[0]), float(b[1])), float(w)
        )
    raise ValueError(f"corridor {c!r}: expected (a, b) or (a, b, width_m)")


def _interior_interval(
    p0: np.ndarray,
    d: np.ndarray,
    center: np.ndarray,
    axis: np.ndarray,
    normal: np.ndarray,
    half_l: float,
    half_w: float,
) -> tuple[float, float] | None:
    """Parameters t in [0, 1] where p0 + t d is strictly inside the rectangle (Liang-Barsky)."""
    lo, hi = 0.0, 1.0
    rel = p0 - center
    for direction, half in ((axis, half_l), (normal, half_w)):
        s0 = float(rel @ direction)
        ds = float(d @ direction)
        lim = half - 1e-7  # strictly inside: an edge lying on another edge stays a wall
        if abs(ds) < _EPS:
            if not -lim < s0 < lim:
                return None
            continue
        t1, t2 = (-lim - s0) / ds, (lim - s0) / ds
        if t1 > t2:
            t1, t2 = t2, t1
        lo, hi = max(lo, t1), min(hi, t2)
        if lo >= hi:
            return None
    return lo, hi


def _union_boundary(
    centers: np.ndarray,
    axes: np.ndarray,
    half_lengths: np.ndarray,
    half_widths: np.ndarray,
) -> np.ndarray:
    """Wall segments (W, 2, 2): the parts of rectangle edges not inside another rectangle."""
    n = len(centers)
    if n == 0:
        return np.zeros((0, 2, 2))
    normals = np.stack([-axes[:, 1], axes[:, 0]], axis=1)
    reach = np.hypot(half_lengths, half_widths)
    gaps = np.hypot(*(centers[:, None, :] - centers[None, :, :]).transpose(2, 0, 1))
    near = gaps <= reach[:, None] + reach[None, :]
    walls: list[np.ndarray] = []
    for i in range(n):
        u = axes[i] * half_lengths[i]
        v = normals[i] * half_widths[i]
        c = centers[i]
        corners = [c - u - v, c + u - v, c + u + v, c - u + v]
        others = [j for j in np.flatnonzero(near[i]) if j != i]
        for k in range(4):
            p0, p1 = corners[k], corners[(k + 1) % 4]
            d = p1 - p0
            covered = []
            for j in others:
                iv = _interior_interval(
                    p0,
                    d,
                    centers[j],
                    axes[j],
                    normals[j],
                    half_lengths[j],
                    half_widths[j],
                )
                if iv is not None:
                    covered.append(iv)
            edge_len = float(np.hypot(*d))
            for t0, t1 in _complement(covered):
                if (t1 - t0) * edge_len > 1e-6:
                    walls.append(np.stack([p0 + t0 * d, p0 + t1 * d]))
    return np.array(walls) if walls else np.zeros((0, 2, 2))


def _complement(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """[0, 1] minus the union of the given intervals."""
    out = []
    cursor = 0.0
    for lo, hi in sorted(intervals):
        if lo > cursor:
            out.append((cursor, lo))
        cursor = max(cursor, hi)
    if cursor < 1.0:
        out.append((cursor, 1.0))
    return out
