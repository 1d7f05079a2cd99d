"""Where the control API's socket lives.

Under systemd the unit's `RuntimeDirectory=alpha-n` gives `$RUNTIME_DIRECTORY`
(/run/alpha-n, mode 0750, the service's group); on the robot backend without it,
/run/alpha-n; off the robot a per-user directory: `$XDG_RUNTIME_DIR/alpha-n` (the login
session's private tmpfs), else the state directory (the journal's). A Unix socket's path
is at most 107 bytes long: a longer one is refused by name when the daemon binds it.
"""

from __future__ import annotations

import os
from pathlib import Path

SOCKET_FILE = "control.sock"
#: the service's socket (the unit's RuntimeDirectory=alpha-n)
ROBOT_SOCKET = Path("/run/alpha-n") / SOCKET_FILE
#: sun_path holds 108 bytes with its terminating NUL
MAX_SOCKET_PATH_BYTES = 107


def default_control_socket(backend: str = "sim") -> Path:
    """The socket when `[runtime] control_socket` is not set (see the module doc)."""
    systemd = os.environ.get("RUNTIME_DIRECTORY", "")
    if systemd:
        return Path(systemd.split(":")[0]) / SOCKET_FILE  # several: the first is ours
    if backend == "robot":
        return ROBOT_SOCKET
    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    if os.path.isabs(xdg):
        return Path(xdg) / "alpha-n" / SOCKET_FILE
    from alpha_n_daemon.runtime.journal import default_state_dir

    return default_state_dir(backend) / SOCKET_FILE


def control_socket_path(setting: str | os.PathLike[str] | None, backend: str = "sim") -> Path:
    """The socket `[runtime] control_socket` names (None: the default; `~` expanded)."""
    if setting is None:
        return default_control_socket(backend)
    return Path(os.fspath(setting)).expanduser()


def client_socket_path() -> Path:
    """Where a client looks without being told: the service's socket if it is there (or
    cannot be looked at: the client then says so), else this user's default if that is
    there (a simulated daemon started by hand), else the service's (whose absence the
    client reports)."""
    service = default_control_socket("robot")
    try:
        service.stat()
    except PermissionError:
        return service
    except OSError:
        own = default_control_socket("sim")
        return own if os.path.exists(own) else service
    return service
