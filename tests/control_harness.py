"""A real simulated daemon serving its control API on a real Unix socket, for the API and
CLI tests: the daemon (runtime/supervisor.py, the simulated robot, virtual time) runs on
its own thread's event loop, the test talks to it over the socket like any client.

Virtual time: the clock jumps while a mission is driven (a mission's minutes take a
second or two) and keeps real-time pace while the daemon waits for commands or is paused,
so what a test sees standing still, stands still for real.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alpha_n_daemon.api.client import ClientError, ControlClient
from alpha_n_daemon.api.listener import ControlSocket
from alpha_n_daemon.config import AlphaNConfig
from alpha_n_daemon.runtime.journal import Journal
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from tests.sim.harness import RELIABLE_SIM, config

#: a long delivery: in virtual time its 1-hour wait at F keeps it running for many seconds
LONG = {"source": "A", "destination": "F", "wait_s": 3600.0}
#: a short one: there and back (6 m each way) in a second or two
SHORT = {"source": "A", "destination": "D", "wait_s": 0.0}


class DaemonThread:
    """The daemon on a thread; `client` talks to it, `stop()` ends it (exit code back)."""

    def __init__(self, daemon: Daemon, socket_path: Path):
        self.daemon = daemon
        self.socket_path = socket_path
        self.client = ControlClient(socket_path, timeout_s=10.0)
        self.exit_code: int | None = None
        self.error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._serve, name="daemon", daemon=True)

    def _serve(self) -> None:
        try:
            with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
                self._loop = runner.get_loop()
                self.exit_code = runner.run(self.daemon.run())
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            self.error = exc

    def start(self) -> DaemonThread:
        self._thread.start()
        wait_for(lambda: self._up(), what="the daemon to answer")
        return self

    def _up(self) -> bool:
        if self.error is not None:
            raise self.error
        try:
            self.client.status()
        except ClientError:
            return False
        return True

    def stop(self, timeout_s: float = 20.0) -> int | None:
        if self._loop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self.daemon.request_stop, "test over")
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the daemon did not stop"
        if self.error is not None:
            raise self.error
        return self.exit_code


def wait_for(predicate: Callable[[], Any], timeout_s: float = 30.0, what: str = "it",
             every_s: float = 0.01) -> Any:
    """Poll until `predicate()` is truthy (its value back); fail after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(every_s)


def api_config(*overrides: dict[str, Any], missions: list[dict[str, Any]] | None = None
               ) -> AlphaNConfig:
    return config(RELIABLE_SIM, {"missions": missions or []}, *overrides)


@contextmanager
def running_daemon(folder: Path, cfg: AlphaNConfig | None = None,
                   journal: bool = False) -> Iterator[DaemonThread]:
    """A daemon with its control socket at `folder`/control.sock (and its journal in
    `folder` when asked); stopped at the end, which must be a clean exit 0 that removes
    the socket."""
    path = folder / "control.sock"
    control = ControlSocket.bind(path)
    log = Journal.open(folder / "journal.sqlite3") if journal else None
    handle = DaemonThread(Daemon(cfg or api_config(), control=control, journal=log), path)
    try:
        yield handle.start()
    finally:
        code = handle.stop()
    assert code == 0
    assert not path.exists()


def mission_state(handle: DaemonThread, ref: str) -> str:
    return handle.client.mission(ref)["state"]


def phase(handle: DaemonThread) -> str | None:
    mission = handle.client.status()["mission"]
    return None if mission is None else mission["progress"]["phase"]


def as_nobody(work: Callable[[], str]) -> str:
    """What `work()` returns when run as another user: a forked child drops to `nobody`
    (uid and gid 65534, no other groups) and runs it; needs root. Root is never refused by
    a file's mode, so this is how a root test sees what another user gets."""
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: drop the user, run, report, _exit (no cleanup of the parent's)
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            os.write(write_end, work().encode())
        finally:
            os._exit(0)
    os.close(write_end)
    os.waitpid(pid, 0)
    with os.fdopen(read_end, "rb") as pipe:
        return pipe.read().decode()
