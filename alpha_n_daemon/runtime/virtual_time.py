"""An asyncio event loop whose clock jumps ahead whenever every task is waiting.

The simulated robot runs the same task code as the real one; only the clock differs. An
asyncio loop sleeps in `selector.select(timeout)` until the next timer is due. Here that
sleep is skipped: the loop first checks (without blocking) whether any I/O is ready, and if
nothing is, moves its virtual clock forward by `timeout` and returns, so the due timer fires
at once. Two minutes of waiting at the destination take microseconds.

Rules that keep this deterministic:
- every task reads time from `loop.time()`, never `time.monotonic()`;
- nothing in a virtual-time run may depend on threads (they run in real time while the
  clock jumps): simulated drivers are called inline, not through worker threads;
- real I/O (a signal arriving on the loop's wake-up pipe) still works: it is polled at
  every step, and a loop with no timers at all blocks on it for real.

Idle: jumping is what makes a mission fast, but a daemon that stays up after its missions
(`exit_when_done = false`) has periodic tasks (the speed loop, the pollers) and nothing to
wait for; jumping from timer to timer would keep a core busy forever for no simulated
purpose. `pace_real_time()` switches the loop to real-time pacing: each wait is slept for
real (signals and other I/O still wake it at once) and the virtual clock then moves by the
time waited, so the same tasks tick at their real rates and the clock still only moves
while the loop waits. The supervisor switches once the missions are done; with the control
API on, the executor switches back to jumping while a submitted mission is driven
(`pace_real_time(False)`) and to pacing again when it waits for commands.
"""

from __future__ import annotations

import asyncio
import selectors
import time


class _JumpingSelector(selectors.BaseSelector):
    """Wraps the loop's real selector; turns waiting into clock jumps."""

    def __init__(self, real: selectors.BaseSelector, loop: VirtualTimeLoop):
        self._real = real
        self._loop = loop

    def select(self, timeout: float | None = None):
        if self._loop.paced:
            return self._paced_select(timeout)
        ready = self._real.select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer pending: only outside I/O can wake us
            return self._real.select(None)
        self._loop.advance(timeout)
        return []

    def _paced_select(self, timeout: float | None):
        began = time.monotonic()
        ready = self._real.select(timeout)
        if timeout is not None and timeout > 0:
            # Timed out: the due timer must fire now, so move the whole wait (an early
            # return must not leave it a hair short); woken by I/O: only the time waited.
            waited = time.monotonic() - began
            self._loop.advance(min(waited, timeout) if ready else timeout)
        return ready

    # The rest is plain delegation.
    def register(self, fileobj, events, data=None):
        return self._real.register(fileobj, events, data)

    def unregister(self, fileobj):
        return self._real.unregister(fileobj)

    def modify(self, fileobj, events, data=None):
        return self._real.modify(fileobj, events, data)

    def close(self) -> None:
        self._real.close()

    def get_key(self, fileobj):
        return self._real.get_key(fileobj)

    def get_map(self):
        return self._real.get_map()


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """`loop.time()` starts at `start` and only moves when the loop would otherwise sleep."""

    virtual_time = True  # timers fire exactly when due (see runtime.timing.timer_lead_s)

    def __init__(self, start: float = 0.0):
        real = selectors.DefaultSelector()
        super().__init__(real)
        self._virtual_now = start
        self.paced = False  # waits are slept for real (see pace_real_time)
        self._selector: selectors.BaseSelector = _JumpingSelector(real, self)

    def pace_real_time(self, paced: bool = True) -> None:
        """From now on sleep each wait for real instead of jumping (an idle daemon);
        `paced=False` goes back to jumping."""
        self.paced = paced

    def time(self) -> float:
        return self._virtual_now

    def advance(self, seconds: float) -> None:
        if seconds > 0:
            self._virtual_now += seconds


def new_event_loop(virtual: bool) -> asyncio.AbstractEventLoop:
    return VirtualTimeLoop() if virtual else asyncio.new_event_loop()
