"""Suite-wide set-up: quiet logs (warnings and worse, on stderr) unless a test configures its
own."""

from __future__ import annotations

import logging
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
