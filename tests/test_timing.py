"""runtime.timing: the period-error statistics and how early a periodic task aims its timer."""

from __future__ import annotations

import asyncio

import pytest

from alpha_n_daemon.runtime.timing import SELECTOR_ROUNDING_S, PeriodStats, timer_lead_s
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop


def test_errors_count_by_size_either_way() -> None:
    stats = PeriodStats()
    for error in (-0.0004, 0.0002, 0.001, -0.003):
        stats.add(error)
    s = stats.summary_ms()
    assert s["n"] == 4 and s["max_ms"] == pytest.approx(3.0)
    assert s["p50_ms"] == pytest.approx(0.7)  # median of 0.2, 0.4, 1.0, 3.0 ms
    assert PeriodStats().summary_ms()["n"] == 0


def test_real_loops_aim_half_the_selector_rounding_early_virtual_ones_not_at_all() -> None:
    real, virtual = asyncio.new_event_loop(), VirtualTimeLoop()
    try:
        assert timer_lead_s(real) == pytest.approx(0.5 * SELECTOR_ROUNDING_S)
        assert timer_lead_s(virtual) == 0.0
    finally:
        real.close()
        virtual.close()
