"""One simulated mission, run in-process from a config dict, summed up in a small record.

The record is JSON-able and, apart from `wall_s`, a function of the config alone: the
simulated world draws every random number from `[simulation] seed`, and the daemon runs on
the virtual-time loop, so the same config gives the same record in any process, after any
other trial.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Iterator
from typing import Any

import structlog
from structlog.typing import EventDict

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import AlphaNConfig, validate_config
from alpha_n_daemon.mission_report import MissionResult
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop

#: the record's fields that depend on the host, not on the config
HOST_FIELDS = ("wall_s",)


def silence_logging(errors: list[dict[str, Any]] | None = None) -> None:
    """Send every structlog line nowhere: levels below `error` are filtered out, and the
    `error` and `critical` events are appended to `errors` (when given), never printed."""

    def keep(_logger: Any, _name: str, event: EventDict) -> EventDict:
        if errors is not None:
            errors.append(dict(event))
        raise structlog.DropEvent

    structlog.configure(
        processors=[keep],
        wrapper_class=structlog.make_filtering_bound_logger(logging.ERROR),
        logger_factory=structlog.ReturnLoggerFactory(),
        cache_logger_on_first_use=False,
    )


@contextlib.contextmanager
def quiet_logging(errors: list[dict[str, Any]] | None = None) -> Iterator[None]:
    """A trial's log lines go nowhere (its record says what happened; its error events go
    to `errors`); the caller's structlog set-up is restored afterwards."""
    before = structlog.get_config()
    silence_logging(errors)
    try:
        yield
    finally:
        structlog.configure(**before)


def run_trial(raw: dict[str, Any] | AlphaNConfig, **labels: Any) -> dict[str, Any]:
    """Run the config's first mission on the simulated robot; `labels` are copied into the
    record (the trial's seed, its bucket, ...)."""
    cfg = raw if isinstance(raw, AlphaNConfig) else validate_config(raw, "<trial>")
    if cfg.runtime.backend != "sim" or not cfg.missions:
        raise ValueError("a trial needs the simulated backend and at least one mission")
    t0 = time.perf_counter()
    daemon = Daemon(cfg, None)
    error = None
    events: list[dict[str, Any]] = []
    with quiet_logging(events):
        try:
            loop_factory = VirtualTimeLoop if cfg.simulation.time == "virtual" else None
            with asyncio.Runner(loop_factory=loop_factory) as runner:
                code = runner.run(daemon.run())
            if code == exit_codes.FAULT:  # a task failed: the daemon stopped, not the mission
                failed = [e for e in events if e.get("event") == "task_failed"]
                why = (f"task {failed[0].get('task')!r} failed: {failed[0].get('error')}"
                       if failed else "see the daemon's log")
                error = f"daemon fault (exit {code}): {why}"
        except Exception as exc:  # noqa: BLE001 - one broken trial must not end the experiment
            error = f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - t0
    results = daemon.executor.results if daemon.executor is not None else []
    record = summarize(results[0] if results else None, error)
    record["wall_s"] = round(wall, 3)
    return {**labels, **record}


def summarize(result: MissionResult | None, error: str | None = None) -> dict[str, Any]:
    """The record of one mission (None: the mission never started); `error`: what went
    wrong outside the mission (an exception, a daemon fault): the status is then "error"."""
    if result is None:
        return {"status": "error", "failure": error or "the mission never started",
                "tags_expected": 0, "tags_first_pass": 0, "tags_missed": 0,
                "corridor_tags_missed": 0, "relocations": 0, "relocations_found": 0,
                "relocations_lost": 0, "collisions": None, "sim_time_s": 0.0, "distance_m": 0.0}
    scans = result.relocation_scans
    failure = result.failure
    if error is not None:
        failure = f"{failure}; {error}" if failure else error
    return {
        "status": result.status if error is None else "error",
        "failure": failure,
        "tags_expected": result.tags_expected,
        "tags_first_pass": result.tags_first_pass,
        "tags_missed": len(result.tags_missed),
        "corridor_tags_missed": len(result.corridor_tags_missed),
        "relocations": result.relocations,
        "relocations_found": sum(1 for s in scans if s.get("found") is not None),
        "relocations_lost": sum(1 for s in scans if s.get("found") is None),
        "collisions": result.collisions,
        "sim_time_s": result.sim_time_s,
        "distance_m": result.distance_m,
    }


def without_host_fields(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in HOST_FIELDS}
