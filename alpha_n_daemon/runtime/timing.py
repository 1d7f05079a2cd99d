"""Period-error statistics of a periodic task (the speed loop's loop-lag figures), and how
early to aim a periodic task's timer."""

from __future__ import annotations

import asyncio
import itertools
from collections import deque

import numpy as np

#: asyncio's epoll/poll selectors round each wait up to a whole millisecond, so a timer
#: fires 0-1 ms after it is due (on top of the OS's own wake-up delay)
SELECTOR_ROUNDING_S = 1e-3


def timer_lead_s(loop: asyncio.AbstractEventLoop) -> float:
    """How much earlier than due a periodic task should ask to wake: half the selector's
    rounding, which centres the rounding error on zero. Zero on a virtual-time loop, whose
    clock jumps exactly to each timer."""
    return 0.0 if getattr(loop, "virtual_time", False) else 0.5 * SELECTOR_ROUNDING_S


class PeriodStats:
    """Keeps the last `keep` period-error samples (seconds between a period's start and
    when it was due; `add` takes the signed error and keeps its size)."""

    def __init__(self, keep: int = 50_000):
        self._errors: deque[float] = deque(maxlen=keep)
        self.overruns = 0  # periods skipped because the loop fell a whole period behind

    def add(self, error_s: float) -> None:
        self._errors.append(abs(error_s))

    def __len__(self) -> int:
        return len(self._errors)

    def summary_ms(self, last: int | None = None) -> dict[str, float]:
        """`last`: of the newest that many samples only (cheap enough for a status query
        on the loop; the whole 50,000 cost a few milliseconds)."""
        if not self._errors:
            return {"n": 0, "p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
        errors = self._errors if last is None or last >= len(self._errors) else \
            list(itertools.islice(reversed(self._errors), last))
        a = np.asarray(errors) * 1e3
        return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
                "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
                "overruns": self.overruns}
