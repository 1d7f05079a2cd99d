"""What the CLI tests share: the console entry point run in process, and a subprocess's
CPU use over a stretch of wall time (an idle daemon must not spin)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from alpha_n_daemon.cli import main


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """`alpha-n ARGS` in process: (exit code, stdout, stderr)."""
    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_over(pid: int, settle_s: float, window_s: float) -> tuple[float, float]:
    """(CPU seconds, wall seconds) the process used over `window_s`, after `settle_s`."""
    time.sleep(settle_s)
    cpu0, wall0 = cpu_seconds(pid), time.monotonic()
    time.sleep(window_s)
    return cpu_seconds(pid) - cpu0, time.monotonic() - wall0
