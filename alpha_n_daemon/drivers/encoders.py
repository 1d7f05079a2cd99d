"""Wheel encoder counters fed from GPIO edge callbacks (one thread) and read from another.

Both counters take `time.monotonic_ns()` in the callback, as early as Python allows, and keep
the interval between the last two counted edges for the low-speed RPM estimate. RPi.GPIO
callbacks arrive late (milliseconds under load) and in bursts, so an interval measured
here is only as good as the callback latency; the RPM estimator uses it only when a
counting window holds too few counts.

- `SlotEncoder`: one channel (a slotted disc and an LM393-style sensor). Counts both edges;
  the channel carries no direction, so each edge counts in the direction of the last nonzero
  commanded duty (`set_direction`), +1 before any command. A wheel still coasting through a
  reversal is counted the wrong way for those few edges: inherent to a single channel.
- `QuadratureEncoder`: channels A and B, both edges of both (4 counts per line). Each
  callback reads both levels and looks the (previous, new) state pair up in a 16-entry
  table; a pair where both channels changed means a callback was lost, so the count is
  unknowable for that step: counted in `errors`, not in `counts`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: an edge older than this makes the interval stale (the wheel has nearly or fully stopped)
DEFAULT_STALE_AFTER_S = 0.5

# Quadrature transition table, index (previous_state << 2) | new_state with state = A << 1 | B.
# Forward (A leads B) runs 00 -> 10 -> 11 -> 01 -> 00, i.e. states 0 -> 2 -> 3 -> 1 -> 0.
_INVALID = 2  # sentinel: both channels changed
QUADRATURE_TABLE: tuple[int, ...] = (
    # new: 0   1         2         3
    0, -1, +1, _INVALID,  # previous 0 (A0 B0)
    +1, 0, _INVALID, -1,  # previous 1 (A0 B1)
    -1, _INVALID, 0, +1,  # previous 2 (A1 B0)
    _INVALID, +1, -1, 0,  # previous 3 (A1 B1)
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class EncoderSnapshot:
    """One consistent read of a counter."""

    counts: int
    edge_interval_s: float | None  # last two counted edges apart; None: unknown or stale
    last_edge_age_s: float | None  # since the last counted edge; None: no edge yet
    edges: int  # callbacks that changed the count
    errors: int  # invalid transitions (quadrature only)


class _EdgeTimer:
    """Counts and edge timing shared by both encoders; callers hold the lock."""

    def __init__(self, clock_ns: Callable[[], int]) -> None:
        self._clock_ns = clock_ns
        self.lock = threading.Lock()
        self.counts = 0
        self.edges = 0
        self.errors = 0
        self.last_ns: int | None = None
        self.interval_ns: int | None = None

    def count(self, delta: int, now_ns: int) -> None:
        self.counts += delta
        self.edges += 1
        if self.last_ns is not None:
            self.interval_ns = now_ns - self.last_ns
        self.last_ns = now_ns

    def lose_track(self, now_ns: int) -> None:
        # The edges between are unknown, so no interval spans this one.
        self.errors += 1
        self.last_ns = now_ns
        self.interval_ns = None

    def snapshot(self, stale_after_s: float) -> EncoderSnapshot:
        now_ns = self._clock_ns()
        with self.lock:
            counts, edges, errors = self.counts, self.edges, self.errors
            last_ns, interval_ns = self.last_ns, self.interval_ns
        age = None if last_ns is None else max(0, now_ns - last_ns) / 1e9
        interval = None if interval_ns is None or interval_ns <= 0 else interval_ns / 1e9
        if age is not None and age > stale_after_s:
            interval = None
        return EncoderSnapshot(counts, interval, age, edges, errors)


class SlotEncoder:
    """Single-channel counter: both edges, direction from the commanded sign."""

    def __init__(self, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._clock_ns = clock_ns
        self._timer = _EdgeTimer(clock_ns)
        self._direction = 1

    def set_direction(self, commanded: float) -> None:
        """Tell the counter the sign of the duty now commanded; zero keeps the last sign."""
        if commanded:
            self._direction = 1 if commanded > 0 else -1

    def on_edge(self, channel: int) -> None:
        """RPi.GPIO edge callback (any edge of channel A)."""
        now = self._clock_ns()
        with self._timer.lock:
            self._timer.count(self._direction, now)

    def snapshot(self, stale_after_s: float = DEFAULT_STALE_AFTER_S) -> EncoderSnapshot:
        return self._timer.snapshot(stale_after_s)


class QuadratureEncoder:
    """A/B quadrature counter; `read_a`/`read_b` return the channels' current levels."""

    def __init__(
        self,
        read_a: Callable[[], int],
        read_b: Callable[[], int],
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._read_a = read_a
        self._read_b = read_b
        self._clock_ns = clock_ns
        self._timer = _EdgeTimer(clock_ns)
        self._state = self._read_state()

    def _read_state(self) -> int:
        return (1 if self._read_a() else 0) << 1 | (1 if self._read_b() else 0)

    def on_edge(self, channel: int) -> None:
        """RPi.GPIO edge callback for either channel: decode from both levels now."""
        now = self._clock_ns()
        with self._timer.lock:  # one callback thread, but keep state and count in step
            new = self._read_state()
            step = QUADRATURE_TABLE[(self._state << 2) | new]
            self._state = new
            if step == _INVALID:
                self._timer.lose_track(now)
            elif step:
                self._timer.count(step, now)

    def snapshot(self, stale_after_s: float = DEFAULT_STALE_AFTER_S) -> EncoderSnapshot:
        return self._timer.snapshot(stale_after_s)
