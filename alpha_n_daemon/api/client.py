"""The control API's synchronous client (the `alpha-n status`, `submit`, ... commands):
the standard library's http.client over the Unix socket, one connection per request.

Every way the daemon cannot be reached is one ClientError with a one-line message and the
exit code to leave with: no socket there or nothing listening on it (exit_codes.NOT_RUNNING),
a socket this user may not open (exit_codes.NO_ACCESS: the file's mode and group, or a
directory on the way), no answer in time (NOT_RUNNING, "not answering"). A reply with an
error status is an ApiError carrying the reply's JSON (4xx: exit_codes.USAGE, the request
was refused; 5xx: exit_codes.FAULT).
"""

from __future__ import annotations

import errno
import http.client
import json
import os
import socket
from pathlib import Path
from typing import Any
from urllib.parse import quote

from alpha_n_daemon import exit_codes

#: how long one request may take (a cancel waits for the mission's next period)
DEFAULT_TIMEOUT_S = 10.0


class ClientError(Exception):
    """The daemon could not be asked: one line, and the exit code to leave with."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class ApiError(ClientError):
    """The daemon answered with an error status; `doc` is its JSON reply."""

    def __init__(self, status: int, doc: dict[str, Any]):
        error = doc.get("error") or f"HTTP {status}"
        super().__init__(str(error), exit_codes.USAGE if status < 500 else exit_codes.FAULT)
        self.status = status
        self.doc = doc


class _UnixConnection(http.client.HTTPConnection):
    """HTTP on a Unix socket (the host name is only the Host header's)."""

    def __init__(self, path: Path, timeout: float):
        super().__init__("alpha-n", timeout=timeout)
        self.socket_path = path

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        sock.settimeout(self.timeout)
        try:
            sock.connect(os.fspath(self.socket_path))
        except BaseException:
            sock.close()
            raise
        self.sock = sock


class ControlClient:
    def __init__(self, path: str | os.PathLike[str], timeout_s: float = DEFAULT_TIMEOUT_S):
        self.path = Path(path)
        self.timeout_s = timeout_s

    # ------------------------------------------------------------------ the endpoints

    def status(self) -> dict[str, Any]:
        return self.request("GET", "/status")

    def missions(self) -> dict[str, Any]:
        return self.request("GET", "/missions")

    def mission(self, ref: str) -> dict[str, Any]:
        return self.request("GET", f"/missions/{quote(ref, safe='')}")["mission"]

    def submit(self, mission: dict[str, Any]) -> dict[str, Any]:
        return self.request("POST", "/missions", mission)

    def cancel(self, ref: str) -> dict[str, Any]:
        return self.request("POST", f"/missions/{quote(ref, safe='')}/cancel")

    def pause(self) -> dict[str, Any]:
        return self.request("POST", "/pause")

    def resume(self) -> dict[str, Any]:
        return self.request("POST", "/resume")

    def stop(self) -> dict[str, Any]:
        return self.request("POST", "/stop")

    # ------------------------------------------------------------------ plumbing

    def request(self, method: str, target: str, body: dict[str, Any] | None = None
                ) -> dict[str, Any]:
        """One request; the reply's JSON object. Raises ClientError / ApiError."""
        status, doc = self.raw(method, target,
                               None if body is None else json.dumps(body).encode())
        if status >= 400:
            raise ApiError(status, doc)
        return doc

    def raw(self, method: str, target: str, data: bytes | None = None,
            headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
        """The status and the JSON reply, whatever the status (the tests send bodies that
        are not JSON through this)."""
        conn = _UnixConnection(self.path, self.timeout_s)
        sent = dict(headers or {})
        if data is not None:
            sent.setdefault("Content-Type", "application/json")
        try:
            try:
                conn.request(method, target, body=data, headers=sent)
                response = conn.getresponse()
                status, payload = response.status, response.read()
            except OSError as exc:
                raise self._unreachable(exc) from None
            except http.client.HTTPException as exc:
                raise ClientError(f"the daemon on {self.path} broke off the reply "
                                  f"({type(exc).__name__}): is it stopping?",
                                  exit_codes.NOT_RUNNING) from None
        finally:
            conn.close()
        try:
            doc = json.loads(payload.decode("utf-8")) if payload else {}
        except (UnicodeDecodeError, json.JSONDecodeError):
            doc = {"error": payload.decode("utf-8", "replace").strip()[:200]}
        if not isinstance(doc, dict):
            doc = {"error": "the reply is not a JSON object", "reply": doc}
        return status, doc

    def _unreachable(self, exc: OSError) -> ClientError:
        path = self.path
        if isinstance(exc, TimeoutError):
            return ClientError(f"the daemon is not answering on {path} (no reply within "
                               f"{self.timeout_s:g} s)", exit_codes.NOT_RUNNING)
        if exc.errno in (errno.EACCES, errno.EPERM):
            return ClientError(
                f"permission denied on the control socket {path}: it is for the daemon's "
                "user and group (on the robot: sudo usermod -aG alpha-n $USER, then log in "
                "again)", exit_codes.NO_ACCESS)
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            return ClientError(f"no alpha-n daemon is running: no control socket at {path} "
                               "(is its [runtime] control_api on? --socket / --config name "
                               "another)", exit_codes.NOT_RUNNING)
        if exc.errno == errno.ECONNREFUSED:
            return ClientError(f"no alpha-n daemon is running: nothing listens on {path} "
                               "(left by a daemon that was killed?)", exit_codes.NOT_RUNNING)
        if exc.errno in (errno.ECONNRESET, errno.EPIPE):
            return ClientError(f"the daemon on {path} closed the connection: is it "
                               "stopping?", exit_codes.NOT_RUNNING)
        return ClientError(f"cannot reach the daemon on {path}: "
                           f"{exc.strerror or exc}", exit_codes.NOT_RUNNING)
