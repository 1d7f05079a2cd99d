"""Wheel speed from cumulative encoder counts: a sliding counting window, edge timing when slow.

Counting over a window is accurate when many counts fall into it; at low speed a window sees
0, 1 or 2 counts and the estimate jumps between 0 and a large value. There the time between
the last two edges (measured by the driver at the edge) is the better measure:
`60 / (interval * counts_per_rev)` RPM. An interval only tells how fast the wheel *was*; when
no new edge has arrived for longer than that interval, the wheel has slowed down at least to
`60 / (elapsed * counts_per_rev)`, so the estimate follows that bound down and drops to zero
once no edge came for `stop_after_s`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TypeGuard


class RpmEstimator:
    """Signed RPM of one wheel, fed one sample per control period.

    `counts_per_rev` is decoded counts per wheel revolution (the driver's
    `counts_per_wheel_rev`). Windows with at least `min_window_counts` counts use the counting
    estimate; sparser ones use the edge interval when the driver gives one.
    """

    def __init__(
        self,
        counts_per_rev: float,
        window_s: float = 0.1,
        *,
        min_window_counts: int = 3,
        stop_after_s: float = 0.5,
    ) -> None:
        if not counts_per_rev > 0:
            raise ValueError(f"RpmEstimator: counts_per_rev must be > 0, got {counts_per_rev}")
        if not window_s > 0:
            raise ValueError(f"RpmEstimator: window_s must be > 0, got {window_s}")
        if min_window_counts < 1:
            raise ValueError(
                f"RpmEstimator: min_window_counts must be >= 1, got {min_window_counts}"
            )
        if not stop_after_s > 0:
            raise ValueError(f"RpmEstimator: stop_after_s must be > 0, got {stop_after_s}")
        self.counts_per_rev = float(counts_per_rev)
        self.window_s = float(window_s)
        self.min_window_counts = min_window_counts
        self.stop_after_s = float(stop_after_s)
        self._samples: deque[tuple[float, int]] = deque()
        self._direction = 0  # sign of the last observed count change
        self._last_change_t: float | None = None
        self._rpm = 0.0

    @property
    def rpm(self) -> float:
        """The last estimate returned by update()."""
        return self._rpm

    def reset(self) -> None:
        """Forget all samples (after a driver restart or a count discontinuity)."""
        self._samples.clear()
        self._direction = 0
        self._last_change_t = None
        self._rpm = 0.0

    def update(self, counts: int, t: float, edge_interval_s: float | None = None) -> float:
        """Add the sample (`counts` at time `t`, seconds) and return the signed RPM estimate.

        A sample whose `t` is not after the previous one is ignored (the last estimate is
        returned)."""
        if self._samples:
            last_t, last_counts = self._samples[-1]
            if t <= last_t:
                # No time passed (or a sample timestamp jittered back): nothing new to say.
                # Ignored rather than raised, so timestamp jitter cannot stop a speed loop.
                return self._rpm
            if counts != last_counts:
                self._direction = 1 if counts > last_counts else -1
                self._last_change_t = t
        self._samples.append((t, counts))
        # Keep exactly one sample at or before the window's start so the span covers it.
        while len(self._samples) >= 2 and self._samples[1][0] <= t - self.window_s:
            self._samples.popleft()
        if len(self._samples) < 2:
            self._rpm = 0.0
            return self._rpm

        t0, c0 = self._samples[0]
        delta = counts - c0
        window_rpm = delta / (t - t0) * 60.0 / self.counts_per_rev
        if abs(delta) >= self.min_window_counts:
            self._rpm = window_rpm
        elif self._edge_usable(edge_interval_s):
            self._rpm = self._interval_rpm(t, float(edge_interval_s))
        else:
            self._rpm = window_rpm
        return self._rpm

    def _edge_usable(self, edge_interval_s: float | None) -> TypeGuard[float]:
        return (
            edge_interval_s is not None
            and math.isfinite(edge_interval_s)
            and edge_interval_s > 0
            and self._direction != 0
            and self._last_change_t is not None
        )

    def _interval_rpm(self, t: float, interval_s: float) -> float:
        assert self._last_change_t is not None
        elapsed = t - self._last_change_t
        if elapsed >= self.stop_after_s:
            return 0.0
        # An overdue edge bounds the speed from above: the wheel is at most this fast now.
        period = max(interval_s, elapsed)
        return self._direction * 60.0 / (period * self.counts_per_rev)
