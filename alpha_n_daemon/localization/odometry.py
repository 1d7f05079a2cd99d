"""Differential-drive dead reckoning from cumulative encoder counts, with a short pose
history so a correction measured at an earlier instant (a tag read) can be applied now."""

from __future__ import annotations

import math
from collections import deque

from alpha_n_daemon.messages import Pose


class Odometry:
    def __init__(self, pose: Pose, metres_per_count: float, track_width_m: float,
                 history_s: float = 3.0):
        self._x, self._y, self._theta, self._t = pose.x, pose.y, pose.theta, pose.t
        self.metres_per_count = metres_per_count
        self.track_width_m = track_width_m
        self.history_s = history_s
        self.distance_m = 0.0  # total path length driven (absolute)
        self._last_counts: tuple[int, int] | None = None
        self._history: deque[Pose] = deque([pose])

    @property
    def pose(self) -> Pose:
        return Pose(self._x, self._y, self._theta, self._t)

    def update(self, left_counts: int, right_counts: int, t: float) -> Pose:
        if self._last_counts is None:  # the first reading only sets the baseline
            self._last_counts = (left_counts, right_counts)
            self._t = t
            return self.pose
        dl = (left_counts - self._last_counts[0]) * self.metres_per_count
        dr = (right_counts - self._last_counts[1]) * self.metres_per_count
        self._last_counts = (left_counts, right_counts)
        ds = 0.5 * (dl + dr)
        dtheta = (dr - dl) / self.track_width_m
        mid = self._theta + 0.5 * dtheta  # midpoint rule: exact for arcs to second order
        self._x += ds * math.cos(mid)
        self._y += ds * math.sin(mid)
        self._theta = math.atan2(math.sin(self._theta + dtheta), math.cos(self._theta + dtheta))
        self._t = t
        self.distance_m += abs(ds)
        pose = self.pose
        self._history.append(pose)
        while self._history and self._history[0].t < t - self.history_s:
            self._history.popleft()
        return pose

    def pose_at(self, t: float) -> Pose | None:
        """The estimate at time t (the latest sample not after t); None if older than the
        history kept."""
        if not self._history or t < self._history[0].t:
            return None
        best = self._history[0]
        for pose in self._history:
            if pose.t > t:
                break
            best = pose
        return best

    def travel_direction(self, t: float, window_s: float = 0.2,
                         min_move_m: float = 0.01) -> tuple[float, float] | None:
        """Unit vector of the motion over the `window_s` before t; None when (nearly) still
        or turning in place."""
        now, before = self.pose_at(t), self.pose_at(t - window_s)
        if now is None or before is None:
            return None
        dx, dy = now.x - before.x, now.y - before.y
        size = math.hypot(dx, dy)
        return None if size < min_move_m else (dx / size, dy / size)

    def shift(self, dx: float, dy: float) -> None:
        """Move the estimate (and its history, so later corrections stay consistent)."""
        self._x += dx
        self._y += dy
        self._history = deque(Pose(p.x + dx, p.y + dy, p.theta, p.t) for p in self._history)

    def set_heading(self, theta: float) -> None:
        self._theta = theta

    def reset(self, x: float, y: float) -> None:
        """Re-seat the position (heading and the encoder baseline are kept: no motion lost)."""
        self._x, self._y = x, y
        self._history = deque([self.pose])
