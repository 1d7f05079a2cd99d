"""The control API's listening socket: bound before anything moves, removed on the way out.

`ControlSocket.bind(path)` (blocking: at start-up, as the journal is opened):

- the directory is created if missing (0750: the service's group may enter it);
- a file already there that is not a socket is refused by name (never removed); a socket
  that answers is another daemon's (refused: one daemon per socket); one that refuses the
  connection is a stale one left by a killed daemon and is replaced;
- the socket is bound under a temporary name beside the path, given mode 0660 (the
  daemon's user and group; nobody else may connect: connecting needs write permission on
  the file), made to listen, then renamed onto the path: it appears there complete,
  listening, with its final mode, and a stale one is replaced in one step.

`close()` removes the file if it is still ours (a later daemon's socket at the same path
is left alone) and closes the socket. Every failure is a ControlSocketError: one line naming the
path and why.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import stat
from pathlib import Path

import structlog

from alpha_n_daemon.api.paths import MAX_SOCKET_PATH_BYTES

log = structlog.get_logger("api")

#: the socket's mode: the daemon's user and group read and write (connect), others nothing
SOCKET_MODE = 0o660
#: a directory the daemon creates for it (under systemd the unit's RuntimeDirectoryMode)
DIRECTORY_MODE = 0o750
#: how long the probe of an existing socket waits for an answer
PROBE_TIMEOUT_S = 1.0


class ControlSocketError(Exception):
    """The control socket cannot be used: one line that names the path and why."""


class ControlSocket:
    def __init__(self, path: Path, sock: socket.socket):
        self.path = path
        self.sock = sock
        info = os.stat(path)
        self._ident: tuple[int, int] | None = (info.st_dev, info.st_ino)

    @classmethod
    def bind(cls, path: str | os.PathLike[str], backlog: int = 16) -> ControlSocket:
        path = Path(os.path.abspath(os.fspath(path)))
        temp = path.with_name(f".{path.name}.{os.getpid()}")
        for name in (path, temp):
            size = len(os.fsencode(name))
            if size > MAX_SOCKET_PATH_BYTES:
                raise ControlSocketError(
                    f"control socket {path}: {size} bytes long, a Unix socket's path may be "
                    f"{MAX_SOCKET_PATH_BYTES} at most (the temporary name beside it "
                    f"included): choose a shorter [runtime] control_socket")
        try:
            path.parent.mkdir(mode=DIRECTORY_MODE, parents=True, exist_ok=True)
        except OSError as exc:
            raise ControlSocketError(f"control socket {path}: cannot create "
                                     f"{str(path.parent)!r}: {_why(exc)}") from None
        _check_existing(path)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)  # a killed daemon's with our pid: not a socket anyone uses
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        try:
            sock.bind(os.fspath(temp))
            try:
                os.chmod(temp, SOCKET_MODE)
                sock.listen(backlog)
                os.rename(temp, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(temp)
                raise
            sock.setblocking(False)
            control = cls(path, sock)
        except OSError as exc:
            sock.close()
            raise ControlSocketError(f"control socket {path}: cannot bind it: "
                                     f"{_why(exc)}") from None
        except BaseException:
            sock.close()
            raise
        log.info("control_socket_bound", path=str(path), mode=oct(SOCKET_MODE))
        return control

    def unlink(self) -> None:
        """Remove the socket's file if it is still ours (a new client then hears "not
        running" at once; the open socket stays usable). Idempotent."""
        ident, self._ident = self._ident, None
        if ident is None:
            return
        try:
            info = os.stat(self.path)
            if (info.st_dev, info.st_ino) == ident:
                os.unlink(self.path)
        except OSError:
            pass  # gone already, or not ours to remove

    def close(self) -> None:
        """Remove the file (if still ours) and close the socket. Idempotent."""
        self.unlink()
        self.sock.close()


def _check_existing(path: Path) -> None:
    """A file at `path`: refuse it unless it is a stale socket (which bind replaces)."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise ControlSocketError(f"control socket {path}: {_why(exc)}") from None
    if not stat.S_ISSOCK(info.st_mode):
        raise ControlSocketError(f"control socket {path}: a file that is not a socket is "
                                 "there: remove it or choose another [runtime] "
                                 "control_socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    probe.settimeout(PROBE_TIMEOUT_S)
    try:
        probe.connect(os.fspath(path))
    except (ConnectionRefusedError, FileNotFoundError):
        log.info("control_socket_stale", path=str(path), detail="replaced")
        return
    except OSError as exc:
        if exc.errno in (errno.EACCES, errno.EPERM):
            raise ControlSocketError(f"control socket {path}: a socket is there that this "
                                     f"user may not use ({_why(exc)})") from None
        if isinstance(exc, TimeoutError):
            pass  # something holds it but does not accept: in use all the same
        else:
            raise ControlSocketError(f"control socket {path}: {_why(exc)}") from None
    finally:
        probe.close()
    raise ControlSocketError(f"control socket {path}: in use by another daemon (it accepts "
                             "connections): one alpha-n daemon per socket")


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)
