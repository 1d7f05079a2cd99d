"""The map's walls ahead of the camera: where the floor is known to stop.

The free-space check finds where the floor stops, whatever stops it, and at a corridor's
end or a junction's corner that is a wall the map already knows. `KnownWalls` gives the
distance from the lens, straight ahead, at which a map wall first enters the path corridor
(the strip `2 * half_width_m` wide ahead of the robot) for the pose the robot believes it
has; the camera task lets the free-space check look only up to a margin short of it
(`tasks.camera`), so a known wall is not an obstacle and an obstacle in front of it still
is. The walls are the outline of the corridors (`navigation.geometry`'s free space of the
floor map: each corridor its width wide, half a width past each end node).
"""

from __future__ import annotations

import math

import numpy as np

from alpha_n_daemon.navigation.geometry import FloorMapLike, free_space_from_floor_map


class KnownWalls:
    """Wall segments (N, 2, 2) in world metres; `distance_ahead` per pose."""

    def __init__(self, segments: np.ndarray) -> None:
        seg = np.asarray(segments, np.float64).reshape(-1, 2, 2)
        self.a = seg[:, 0, :].copy()
        self.b = seg[:, 1, :].copy()

    @classmethod
    def from_floor_map(cls, floor_map: FloorMapLike) -> KnownWalls:
        return cls(free_space_from_floor_map(floor_map).walls)

    def __len__(self) -> int:
        return len(self.a)

    def distance_ahead(self, x: float, y: float, heading: float, lens_offset_m: float,
                       half_width_m: float) -> float:
        """Forward distance from the lens to the nearest wall inside the corridor strip
        ahead of a robot at (x, y, heading) (inf when none)."""
        if not len(self.a):
            return math.inf
        c, s = math.cos(heading), math.sin(heading)
        lx, ly = x + lens_offset_m * c, y + lens_offset_m * s

        def local(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            dx, dy = p[:, 0] - lx, p[:, 1] - ly
            return dx * c + dy * s, -dx * s + dy * c

        fa, la = local(self.a)
        fb, lb = local(self.b)
        df, dl = fb - fa, lb - la
        # the parameter interval of each segment inside |lateral| <= half_width ...
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half_width_m - la) / dl
            t2 = (half_width_m - la) / dl
        flat = np.abs(dl) < 1e-12
        lo = np.where(flat, np.where(np.abs(la) <= half_width_m, 0.0, np.inf),
                      np.minimum(t1, t2))
        hi = np.where(flat, np.where(np.abs(la) <= half_width_m, 1.0, -np.inf),
                      np.maximum(t1, t2))
        # ... and ahead of the lens (forward > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = -fa / df
        along = np.abs(df) >= 1e-12
        lo = np.where(along & (df > 0), np.maximum(lo, t0), lo)
        hi = np.where(along & (df < 0), np.minimum(hi, t0), hi)
        behind = ~along & (fa <= 0)
        lo, hi = np.maximum(lo, 0.0), np.minimum(hi, 1.0)
        ok = (lo <= hi) & ~behind
        if not ok.any():
            return math.inf
        # forward distance is linear along a segment: its least value is at an end
        f_lo = fa[ok] + lo[ok] * df[ok]
        f_hi = fa[ok] + hi[ok] * df[ok]
        return float(max(0.0, np.minimum(f_lo, f_hi).min()))
