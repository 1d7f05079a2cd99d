"""Where blocking driver calls and CPU-heavy work run, so the event loop never stalls.

On the robot each device gets its own worker thread (Klipper's rule: blocking I/O on one bus
never queues behind another), and the detector gets one for inference. In a virtual-time
simulation the work runs inline on the loop: the simulated drivers never block, and threads
would run in real time while the clock jumps (non-determinism).
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import ParamSpec, Protocol, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


class DeviceWorker(Protocol):
    name: str

    async def call(self, fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> R: ...

    def shutdown(self) -> None: ...


class ThreadWorker:
    """One thread for one device; calls keep the caller's contextvars (structlog bindings)."""

    def __init__(self, name: str):
        self.name = name
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"alpha-n-{name}")

    async def call(self, fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> R:
        ctx = contextvars.copy_context()
        bound = functools.partial(ctx.run, fn, *args, **kwargs)
        return await asyncio.get_running_loop().run_in_executor(self._pool, bound)

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class InlineWorker:
    """Runs the call on the loop itself (simulated devices that never block).

    `delay_s` models how long the real work takes (a detector's inference time): the
    result is handed back only after that much loop time, as a thread's would be.
    """

    def __init__(self, name: str, delay_s: float = 0.0):
        self.name = name
        self.delay_s = delay_s

    async def call(self, fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> R:
        result = fn(*args, **kwargs)
        if self.delay_s > 0:
            await asyncio.sleep(self.delay_s)
        return result

    def shutdown(self) -> None:
        pass
