"""Period-error statistics of a periodic task (the speed loop's loop-lag figures)."""

from __future__ import annotations

from collections import deque

import numpy as np


class PeriodStats:
    """Keeps the last `keep` lateness samples (seconds a period started late)."""

    def __init__(self, keep: int = 50_000):
        self._late: deque[float] = deque(maxlen=keep)
        self.overruns = 0  # periods skipped because the loop fell a whole period behind

    def add(self, lateness_s: float) -> None:
        self._late.append(lateness_s)

    def __len__(self) -> int:
        return len(self._late)

    def summary_ms(self) -> dict[str, float]:
        if not self._late:
            return {"n": 0, "p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
        a = np.asarray(self._late) * 1e3
        return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
                "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
                "overruns": self.overruns}
