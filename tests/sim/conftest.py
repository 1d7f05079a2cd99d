"""Every asyncio test in this folder runs on the virtual-time loop: the daemon's 120 s wait
and its 50 Hz speed loop take milliseconds, deterministically."""

from __future__ import annotations

import pytest

from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop


def pytest_asyncio_loop_factories(config: pytest.Config, item: pytest.Item):
    return {"virtual_time": VirtualTimeLoop}
