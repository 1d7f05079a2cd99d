"""Suite-wide set-up: quiet logs (warnings and worse, on stderr) unless a test configures its
own; the daemon's state directory (its mission journal) in a temporary directory."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Iterator

import pytest
import structlog
from structlog.testing import capture_logs

from alpha_n_daemon.runtime.logging import MissionContext, configure_logging

configure_logging("console", MissionContext(), "warning", stream=sys.stderr)


@pytest.fixture
def all_logs() -> Iterator[list[dict]]:
    """Every log event, info and debug included (the suite logs warnings and worse)."""
    saved = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG))
    try:
        with capture_logs() as logs:
            yield logs
    finally:
        structlog.configure(**saved)



@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """One intra-op torch thread: deterministic sums and no fight over the shared cores."""
    import torch  # here, not at the top: most of the suite never needs torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session", autouse=True)
def _state_dir_off_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """`alpha-n run` keeps a mission journal in its state directory: in the tests (and the
    daemons they start as processes, which inherit the environment) that is a temporary
    one, never the user's ~/.local/state or /var/lib/alpha-n. A test of its own journal
    sets `[runtime] state_dir` to its tmp_path."""
    state = tmp_path_factory.mktemp("state")
    saved = {k: os.environ.get(k) for k in ("STATE_DIRECTORY", "XDG_STATE_HOME")}
    os.environ["STATE_DIRECTORY"] = str(state / "alpha-n")
    os.environ["XDG_STATE_HOME"] = str(state)
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
