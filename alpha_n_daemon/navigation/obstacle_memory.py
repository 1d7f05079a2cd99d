"""Short-lived memory of obstacles seen near the robot.

The camera sees a narrow cone ahead, and the detector misses some frames, so the planner
needs the obstacles it saw a moment ago: a box the robot is driving past leaves the field of
view long before it is behind the robot. The memory:

* merges a sighting into a remembered obstacle within `merge_distance_m` of where that
  obstacle is predicted to be (so a walking person keeps one identity); the position moves
  towards the sighting by `position_alpha`, the velocity is the slope of the last
  `velocity_window_s` of sightings, which the planner extrapolates;
* lets a moving obstacle that left the camera's cone coast along its velocity for
  `velocity_hold_s` (a person walking out of view is still walking);
* forgets an obstacle not seen for `ttl_s`;
* with `clear_when_seen_free`, drops an obstacle that lies in the camera's current view, in
  range and not hidden behind something seen nearer, yet was not seen for `clear_misses`
  consecutive views (the place is seen free: the person walked away).

All times are the caller's clock (the loop's time), never read here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from alpha_n_daemon.navigation.config import ObstacleMemoryConfig
from alpha_n_daemon.navigation.kinematics import wrap_angle


@dataclass(slots=True)
class RememberedObstacle:
    x: float
    y: float
    radius: float
    first_seen: float
    last_seen: float
    vx: float = 0.0
    vy: float = 0.0
    hits: int = 1
    misses: int = 0
    sources: set[str] = field(default_factory=set)
    trail: deque[tuple[float, float, float]] = field(
        default_factory=deque
    )  # raw (t, x, y)


class ObstacleMemory:
    """Remembered obstacles in the map frame; see the module docstring for the rules."""

    def __init__(self, cfg: ObstacleMemoryConfig | None = None) -> None:
        self.cfg = cfg or ObstacleMemoryConfig()
        self._items: list[RememberedObstacle] = []

    def __len__(self) -> int:
        return len(self._items)

    @property
    def items(self) -> tuple[RememberedObstacle, ...]:
        return tuple(self._items)

    def clear(self) -> None:
        self._items.clear()

    def add(
        self,
        point_xy: tuple[float, float],
        radius: float,
        t: float,
        source: str = "camera",
    ) -> RememberedObstacle:
        """Record one sighting; returns the (new or updated) remembered obstacle."""
        x, y = float(point_xy[0]), float(point_xy[1])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(radius)):
            raise ValueError(
                f"obstacle sighting must be finite, got {point_xy}, r={radius}"
            )
        if radius < 0.0:
            raise ValueError(f"obstacle radius must be >= 0, got {radius}")
        cfg = self.cfg
        best, best_d, best_pred = None, math.inf, (x, y)
        for item in self._items:
            px, py = self._predict(item, t)
            # Distance between surfaces, so a big obstacle seen at a slightly different
            # centre (another part of it) still merges.
            d = math.hypot(px - x, py - y) - max(0.0, min(item.radius, radius))
            if d < best_d:
                best, best_d, best_pred = item, d, (px, py)
        if best is None or best_d > cfg.merge_distance_m:
            item = RememberedObstacle(x, y, float(radius), t, t, sources={source})
            item.trail.append((t, x, y))
            self._items.append(item)
            return item
        # Position: the prediction corrected by a share of the residual. Velocity: the
        # least-squares slope of the raw sightings of the last velocity_window_s, which
        # averages detection jitter out instead of integrating it (an alpha-beta filter
        # turns a few cm of jitter into tens of cm/s of phantom motion).
        dt = t - best.last_seen
        if dt > cfg.velocity_hold_s:
            best.trail.clear()  # the track went stale: start the estimate afresh
        best.trail.append((t, x, y))
        while best.trail and t - best.trail[0][0] > cfg.velocity_window_s:
            best.trail.popleft()
        best.vx, best.vy = _slope(best.trail) if cfg.track_velocity else (0.0, 0.0)
        speed = math.hypot(best.vx, best.vy)
        if speed > cfg.max_speed_mps:
            best.vx *= cfg.max_speed_mps / speed
            best.vy *= cfg.max_speed_mps / speed
        a = cfg.position_alpha
        rx, ry = x - best_pred[0], y - best_pred[1]
        best.x, best.y = best_pred[0] + a * rx, best_pred[1] + a * ry
        best.radius += a * (float(radius) - best.radius)
        best.last_seen = max(best.last_seen, t)
        best.hits += 1
        best.misses = 0
        best.sources.add(source)
        return best

    def _predict(self, item: RememberedObstacle, t: float) -> tuple[float, float]:
        """Where a tracked obstacle should be at t (coasting at most velocity_hold_s)."""
        cfg = self.cfg
        if (
            not cfg.track_velocity
            or math.hypot(item.vx, item.vy) < cfg.velocity_deadband_mps
        ):
            return item.x, item.y
        dt = min(max(t - item.last_seen, 0.0), cfg.velocity_hold_s)
        return item.x + item.vx * dt, item.y + item.vy * dt

    def expire(self, t: float) -> None:
        """Forget obstacles not seen for more than ttl_s."""
        ttl = self.cfg.ttl_s
        self._items = [i for i in self._items if t - i.last_seen <= ttl]

    def clear_in_view(
        self,
        pose: tuple[float, float, float],
        fov_rad: float,
        max_range_m: float,
        t: float,
        seen_points: np.ndarray | None,
    ) -> int:
        """Count a miss for each remembered obstacle the sensor should have seen but did not.

        pose: the sensor's pose (x, y, heading); fov_rad: full opening angle; seen_points:
        this view's detections, (M, 2) or (M, 3) with radii (they should also have been
        `add`ed). An obstacle is expected in view when its centre is within range and inside
        the cone and no seen point nearer to the sensor hides it. Returns how many were
        dropped.
        """
        if not self.cfg.clear_when_seen_free or not self._items:
            return 0
        if not 0.0 < fov_rad <= 2.0 * math.pi:
            raise ValueError(f"fov_rad must be in (0, 2 pi], got {fov_rad}")
        px, py, th = pose
        seen = (
            np.zeros((0, 3))
            if seen_points is None
            else np.asarray(seen_points, dtype=float)
        )
        if seen.size == 0:
            seen = np.zeros((0, 3))
        elif seen.ndim != 2 or seen.shape[1] not in (2, 3):
            raise ValueError(
                f"seen_points must be (M, 2) or (M, 3), got shape {seen.shape}"
            )
        elif seen.shape[1] == 2:
            seen = np.concatenate([seen, np.zeros((len(seen), 1))], axis=1)
        s_rel = seen[:, :2] - (px, py)
        s_rng = np.hypot(s_rel[:, 0], s_rel[:, 1])
        s_brg = np.arctan2(s_rel[:, 1], s_rel[:, 0])
        s_half = np.arcsin(np.clip(seen[:, 2] / np.maximum(s_rng, 1e-9), 0.0, 1.0))

        dropped = 0
        keep: list[RememberedObstacle] = []
        for item in self._items:
            rng = math.hypot(item.x - px, item.y - py)
            brg = math.atan2(item.y - py, item.x - px)
            in_view = rng <= max_range_m and abs(wrap_angle(brg - th)) <= 0.5 * fov_rad
            if not in_view or item.last_seen >= t:
                keep.append(item)
                continue
            if len(seen):
                near = np.hypot(seen[:, 0] - item.x, seen[:, 1] - item.y)
                if (near <= self.cfg.merge_distance_m + item.radius).any():
                    item.misses = 0
                    keep.append(item)
                    continue
                my_half = math.asin(min(1.0, item.radius / max(rng, 1e-9)))
                hidden = (s_rng < rng - item.radius) & (
                    np.abs(wrap_angle(s_brg - brg)) < s_half + my_half
                )
                if hidden.any():
                    keep.append(item)
                    continue
            item.misses += 1
            if item.misses >= self.cfg.clear_misses:
                dropped += 1
            else:
                keep.append(item)
        self._items = keep
        return dropped

    def obstacles(self, t: float) -> np.ndarray:
        """Live obstacles at time t as (N, 5) [x, y, radius, vx, vy]; expires old ones first.

        A moving obstacle that has not been seen for a moment (it walked out of the camera's
        cone) coasts along its velocity for up to velocity_hold_s, then stays where it was
        last predicted, with velocity 0. Speeds below the deadband are reported as 0, so
        detection jitter on a static box does not look like motion.
        """
        self.expire(t)
        cfg = self.cfg
        out = np.zeros((len(self._items), 5))
        for k, i in enumerate(self._items):
            vx, vy = i.vx, i.vy
            if not cfg.track_velocity or math.hypot(vx, vy) < cfg.velocity_deadband_mps:
                out[k] = (i.x, i.y, i.radius, 0.0, 0.0)
                continue
            age = t - i.last_seen
            coast = min(max(age, 0.0), cfg.velocity_hold_s)
            x, y = i.x + vx * coast, i.y + vy * coast
            if age > cfg.velocity_hold_s:
                vx = vy = 0.0
            out[k] = (x, y, i.radius, vx, vy)
        return out


def _slope(trail: deque[tuple[float, float, float]]) -> tuple[float, float]:
    """Least-squares velocity of (t, x, y) samples; 0 until they span 0.3 s (3+ samples)."""
    if len(trail) < 3 or trail[-1][0] - trail[0][0] < 0.3:
        return 0.0, 0.0
    arr = np.array(trail)
    tc = arr[:, 0] - arr[:, 0].mean()
    den = float(tc @ tc)
    return float(tc @ (arr[:, 1] - arr[:, 1].mean()) / den), float(
        tc @ (arr[:, 2] - arr[:, 2].mean()) / den
    )
