"""Typed channels between tasks.

- `Latest[T]`: state that is sampled (pose, wheel speeds, the newest frame). A writer
  overwrites; a reader gets the newest value and may wait for one newer than what it saw, so
  a slow reader skips stale values instead of queueing them.
- `Events[T]`: events that must not be lost (tag reads, mission events). Bounded FIFO: when a
  reader falls behind, the writer waits (back-pressure) instead of dropping; `publish_nowait`
  raises `ChannelFull`, which the caller treats as a fault.

Both are loop-only (asyncio objects are not thread-safe): a driver thread hands values over
with `loop.call_soon_threadsafe(channel.publish, value)`.
"""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class ChannelFull(Exception):
    pass


class Latest(Generic[T]):
    def __init__(self, name: str, initial: T | None = None):
        self.name = name
        self._value: T | None = initial
        self._version = 0 if initial is None else 1
        self._changed = asyncio.Event()

    def publish(self, value: T) -> None:
        self._value = value
        self._version += 1
        self._changed.set()
        self._changed.clear()  # waiters already woken; later waiters wait for the next one

    @property
    def value(self) -> T | None:
        return self._value

    @property
    def version(self) -> int:
        return self._version

    async def next_after(self, version: int) -> tuple[T, int]:
        """The newest value whose version is above `version` (waits if there is none)."""
        while self._version <= version:
            await self._changed.wait()
        assert self._value is not None
        return self._value, self._version


class Events(Generic[T]):
    def __init__(self, name: str, capacity: int = 256):
        self.name = name
        self._queue: asyncio.Queue[T] = asyncio.Queue(maxsize=capacity)

    async def publish(self, event: T) -> None:
        await self._queue.put(event)

    def publish_nowait(self, event: T) -> None:
        try:
            self._queue.put_nowait(event)
        except asyncio.QueueFull:
            raise ChannelFull(f"event channel {self.name!r} is full: its reader stalled") from None

    async def get(self) -> T:
        return await self._queue.get()

    def get_nowait(self) -> T | None:
        try:
            return self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def drain(self) -> list[T]:
        out: list[T] = []
        while (item := self.get_nowait()) is not None:
            out.append(item)
        return out

    def __len__(self) -> int:
        return self._queue.qsize()
