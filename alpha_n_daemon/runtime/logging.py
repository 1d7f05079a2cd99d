"""structlog set-up: readable console lines on a terminal, JSON lines for machines.

Every line carries `event`, `timestamp` (UTC, ISO 8601), `level`, the task's logger name,
the loop clock `t` (virtual seconds in simulation) and, while a mission runs, `mission_id`.
"""

from __future__ import annotations

import asyncio
import logging
import sys
from dataclasses import dataclass
from typing import Any, Literal, TextIO, cast

import structlog

LogFormat = Literal["console", "json"]


@dataclass
class MissionContext:
    """What the log processor stamps on every line while a mission runs."""

    mission_id: str | None = None


def _stamp(context: MissionContext):
    def processor(_logger: Any, _name: str, event: dict[str, Any]) -> dict[str, Any]:
        if context.mission_id is not None:
            event.setdefault("mission_id", context.mission_id)
        try:
            event.setdefault("t", round(asyncio.get_running_loop().time(), 3))
        except RuntimeError:
            pass  # not inside the loop (start-up, shutdown)
        return event

    return processor


class _CurrentStream:
    """Writes to whatever sys.stdout / sys.stderr is *now*: a logger must not keep a stream
    that was swapped out and closed since (a test's capture, a redirect), or every later log
    call, in any task, would raise."""

    def __init__(self, name: str):
        self.name = name

    def write(self, text: str) -> int:
        return getattr(sys, self.name).write(text)

    def flush(self) -> None:
        getattr(sys, self.name).flush()

    def isatty(self) -> bool:
        return getattr(sys, self.name).isatty()


def configure_logging(fmt: LogFormat | None, context: MissionContext, level: str = "info",
                      stream: TextIO | None = None) -> None:
    """`stream` defaults to the process's stdout; sys.stdout / sys.stderr are followed
    through later swaps."""
    out: TextIO | _CurrentStream
    if stream is None or stream is sys.stdout:
        out = _CurrentStream("stdout")
    elif stream is sys.stderr:
        out = _CurrentStream("stderr")
    else:
        out = stream
    if fmt is None:
        fmt = "console" if out.isatty() else "json"
    renderer = (structlog.processors.JSONRenderer() if fmt == "json"
                else structlog.dev.ConsoleRenderer(colors=out.isatty()))
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            _stamp(context),
            structlog.processors.format_exc_info if fmt == "json" else structlog.dev.set_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(logging.getLevelName(level.upper())),
        # PrintLogger only print()s to its file (write + flush), which _CurrentStream has
        logger_factory=structlog.PrintLoggerFactory(cast(TextIO, out)),
        cache_logger_on_first_use=False,
    )
