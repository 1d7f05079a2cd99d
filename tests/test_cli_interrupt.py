"""Ctrl-C before `alpha-n run` takes over SIGINT (while numpy, numba and friends are still
being imported, or a tool is starting) exits 0 with one line on stderr, never a traceback.

No timing: the child sends itself SIGINT from inside the import it is to interrupt (a
meta-path hook), then sleeps until the KeyboardInterrupt ends that sleep, so the
interrupt always lands in the import, wherever the machine's scheduler puts it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import alpha_n_daemon.commands.check_config as check_config_command
import alpha_n_daemon.runtime.logging as runtime_logging
from alpha_n_daemon import cli, exit_codes

REPO = Path(__file__).resolve().parents[1]
CONFIG = str(REPO / "config.toml")

CHILD = """
import importlib.abc, os, signal, sys, time

trigger, entry, args = sys.argv[1], sys.argv[2], sys.argv[3:]
# An inherited SIG_IGN (a test before this one, a background job) would keep Python from
# raising KeyboardInterrupt at all: start the way a terminal's Ctrl-C finds it.
signal.signal(signal.SIGINT, signal.default_int_handler)


class InterruptDuring(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == trigger:
            sys.meta_path.remove(self)
            print(f"interrupting the import of {name}", flush=True)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(30)  # the KeyboardInterrupt ends this (it fails the test otherwise)
        return None


sys.meta_path.insert(0, InterruptDuring())
if entry == "console-script":  # what the installed `alpha-n` script does
    from importlib.metadata import entry_points

    (script,) = entry_points(group="console_scripts", name="alpha-n")
    sys.argv = ["alpha-n", *args]
    sys.exit(script.load()())
else:  # python -m alpha_n_daemon
    import runpy

    sys.argv = ["alpha_n_daemon", *args]
    runpy.run_module("alpha_n_daemon", run_name="__main__", alter_sys=True)
"""


@pytest.mark.parametrize("entry", ["console-script", "-m"])
@pytest.mark.parametrize("trigger", ["numpy", "alpha_n_daemon.commands.run"])
def test_ctrl_c_while_the_modules_load_exits_0_with_one_line(entry: str, trigger: str) -> None:
    proc = subprocess.run([sys.executable, "-c", CHILD, trigger, entry, "check-config", CONFIG],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    # the hook ran, inside the entry point's imports, and the command never did
    assert proc.stdout == f"interrupting the import of {trigger}\n"
    assert proc.stderr == f"{cli.INTERRUPTED}\n"  # one line: no traceback
    assert proc.returncode == exit_codes.OK


def test_ctrl_c_while_setting_up_logging_exits_0(monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(runtime_logging, "configure_logging", interrupted)
    assert cli.main(["check-config", CONFIG]) == exit_codes.OK
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == f"{cli.INTERRUPTED}\n"


def test_ctrl_c_in_a_tool_exits_0_with_one_line(monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    def interrupted(args: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(check_config_command, "run", interrupted)
    assert cli.main(["check-config", CONFIG]) == exit_codes.OK
    assert capsys.readouterr().err == f"{cli.INTERRUPTED}\n"


def test_importing_the_entry_point_loads_nothing_heavy() -> None:
    # The console script imports alpha_n_daemon.cli before main's try: it must stay light.
    probe = ("import sys, alpha_n_daemon.cli; "
             "print(sorted(m for m in ('numpy', 'numba', 'torch', 'cv2', 'structlog', "
             "'alpha_n_daemon.commands') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
