"""The operator's commands (`alpha-n status`, `submit`, `missions`, `cancel`, `pause`,
`resume`, `stop`) against a real simulated daemon on a real socket; their one-line errors
and exit codes when no daemon runs or the socket may not be used; `alpha-n run` with the
control API on: it binds the socket 0660, stays up after its missions at real-time pace,
and removes the socket when stopped; the config's control keys.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import signal
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

import alpha_n_daemon.commands.control as control_command
from alpha_n_daemon import exit_codes
from alpha_n_daemon.api import client as client_module
from alpha_n_daemon.api.paths import ROBOT_SOCKET, client_socket_path, default_control_socket
from alpha_n_daemon.cli import build_parser, main
from tests.cli_helpers import cli, cpu_over
from tests.control_harness import (
    LONG,
    DaemonThread,
    as_nobody,
    mission_state,
    phase,
    running_daemon,
    wait_for,
)
from tests.sim.harness import config

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[DaemonThread]:
    with running_daemon(tmp_path) as handle:
        yield handle


def one_line(err: str, *named: str) -> None:
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for text in named:
        assert text in err, (text, err)


# ----------------------------------------------------------------------- with a daemon


def test_submit_follow_missions_and_status(daemon, capsys):
    sock = str(daemon.socket_path)
    code, out, _ = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "D",
                       "--wait", "0", "--follow", "--timeout", "60")
    assert code == exit_codes.OK
    lines = out.splitlines()
    assert lines[0].startswith("queued 1-") and "A -> D (wait 0 s, back to A)" in lines[0]
    assert lines[-1].endswith(": completed")
    code, out, _ = cli(capsys, "missions", "--socket", sock)
    assert code == 0 and "queue: idle" in out and "completed" in out
    code, out, _ = cli(capsys, "status", "--socket", sock)
    assert code == 0 and out.startswith("alpha-n (sim, virtual time, pid ")
    assert "): idle" in out.splitlines()[0] and "last node A" in out
    code, out, _ = cli(capsys, "status", "--socket", sock, "--json")
    assert code == 0 and json.loads(out)["state"] == "idle"
    code, out, _ = cli(capsys, "missions", "--socket", sock, "--json")
    assert code == 0 and json.loads(out)["finished"][0]["status"] == "completed"


def test_status_watch_looks_again_until_interrupted(daemon, capsys, monkeypatch):
    looks = []

    def sleep(seconds: float) -> None:
        looks.append(seconds)
        if len(looks) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(control_command.time, "sleep", sleep)
    code, out, err = cli(capsys, "status", "--socket", str(daemon.socket_path), "--watch",
                         "--json", "--interval", "0.5")
    assert code == exit_codes.OK and err == "alpha-n: interrupted\n"
    docs = [json.loads(line) for line in out.splitlines()]  # one object a line
    assert len(docs) == 3 and looks == [0.5, 0.5, 0.5]


def test_cancel_pause_resume_stop(daemon, capsys):
    sock = str(daemon.socket_path)
    code, out, _ = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "F",
                       "--wait", "3600")
    mission = out.split()[1].rstrip(":")
    wait_for(lambda: phase(daemon) == "following", what="the robot to drive")
    code, out, _ = cli(capsys, "pause", "--socket", sock)
    assert code == 0 and out.startswith("paused: the robot holds where it stands")
    code, out, _ = cli(capsys, "pause", "--socket", sock)
    assert code == 0 and out.startswith("already held (by pause)")
    code, out, _ = cli(capsys, "resume", "--socket", sock)
    assert code == 0 and out.startswith("resumed (running")
    code, out, _ = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "D",
                       "--no-return", "--heading", "S")
    assert code == 0 and "A -> D (wait 120 s, no return, heading S); 1 ahead" in out
    queued = out.split()[1].rstrip(":")
    code, out, _ = cli(capsys, "cancel", "--socket", sock, mission.split("-")[0])
    assert code == 0 and out.startswith(f"cancelled {mission}: A -> F")
    assert "was running: the robot stopped where it stands" in out and "held" in out
    code, out, _ = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "D")
    assert "the queue is held: `alpha-n resume` starts it" in out
    code, out, _ = cli(capsys, "cancel", "--socket", sock, queued)
    assert code == 0 and out.endswith("(it had not started)\n")
    code, out, _ = cli(capsys, "stop", "--socket", sock)
    assert code == 0 and out.startswith("soft stop: motors off; the queue is held")
    code, out, err = cli(capsys, "cancel", "--socket", sock, mission)
    assert code == exit_codes.USAGE
    one_line(err, f"mission {mission} is already cancelled")
    code, out, err = cli(capsys, "cancel", "--socket", sock, "nope")
    assert code == exit_codes.USAGE
    one_line(err, "no mission 'nope' in this run")
    code, out, _ = cli(capsys, "resume", "--socket", sock)
    assert code == 0 and out.startswith("resumed")
    code, out, _ = cli(capsys, "resume", "--socket", sock)
    assert out == "not held: nothing to resume\n"


def test_a_refused_submission_is_one_line_and_exit_2(daemon, capsys):
    sock = str(daemon.socket_path)
    code, _, err = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "Z")
    assert code == exit_codes.USAGE
    one_line(err, "invalid mission: destination: unknown node 'Z'")
    code, _, err = cli(capsys, "submit", "--socket", sock, "--from", "A", "--to", "F",
                       "--wait", "-5")
    assert code == exit_codes.USAGE
    one_line(err, "wait_s: must be >= 0 and <= 86400 (got -5.0)")
    code, out, _ = cli(capsys, "missions", "--socket", sock)
    assert "no missions yet" in out


def test_follow_gives_up_after_its_timeout(daemon, capsys):
    code, out, err = cli(capsys, "submit", "--socket", str(daemon.socket_path), "--from", "A",
                         "--to", "F", "--wait", "3600", "--follow", "--timeout", "0.3")
    assert code == exit_codes.WAIT_TIMEOUT
    assert err.startswith("error: 1-") and "is still running after 0.3 s" in err


def test_follow_of_a_mission_that_was_cancelled_exits_6(daemon, capsys):
    client = daemon.client
    mission = client.submit(LONG)["mission"]["id"]
    wait_for(lambda: phase(daemon) is not None, what="the mission to start")
    client.cancel(mission)
    assert mission_state(daemon, mission) == "cancelled"
    assert control_command._follow(client, mission, 10.0, quiet=False) == \
        exit_codes.MISSION_FAILED
    out = capsys.readouterr().out
    assert out == f"{mission}: cancelled\n{mission}: cancelled by the operator\n"


# ----------------------------------------------------------------------- no daemon


def test_no_daemon_is_a_distinct_exit_code(tmp_path, capsys):
    for command in (["status"], ["missions"], ["pause"], ["resume"], ["stop"],
                    ["cancel", "1"], ["submit", "--from", "A", "--to", "F"]):
        code, out, err = cli(capsys, *command, "--socket", str(tmp_path / "none.sock"))
        assert code == exit_codes.NOT_RUNNING, command
        one_line(err, "no alpha-n daemon is running: no control socket at")
        assert out == ""


def test_a_socket_the_user_may_not_open_is_a_distinct_exit_code(tmp_path, capsys,
                                                                monkeypatch):
    # What the client does with EACCES, whoever runs the test (root included: see below).
    def refused(self: object) -> None:
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(client_module._UnixConnection, "connect", refused)
    code, out, err = cli(capsys, "status", "--socket", str(tmp_path / "c.sock"))
    assert code == exit_codes.NO_ACCESS and out == ""
    one_line(err, f"permission denied on the control socket {tmp_path / 'c.sock'}",
             "usermod -aG alpha-n")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user")
def test_the_command_run_by_another_user_gets_the_permission_error(tmp_path):
    # A real EACCES: the command run as `nobody` (a forked child) on a socket in a
    # directory it may not enter (pytest's tmp dirs are 0700: root's own).
    build_parser()  # every command module imported here: the child may not read them
    with running_daemon(tmp_path) as handle:
        def status() -> str:
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(["status", "--socket", str(handle.socket_path)])
            return f"{code}\n{err.getvalue()}"

        code, err = as_nobody(status).split("\n", 1)
    assert code == str(exit_codes.NO_ACCESS)
    one_line(err, f"permission denied on the control socket {handle.socket_path}")


def test_the_default_socket_paths(monkeypatch, tmp_path):
    for key in ("RUNTIME_DIRECTORY", "XDG_RUNTIME_DIR"):
        monkeypatch.delenv(key, raising=False)
    assert default_control_socket("robot") == ROBOT_SOCKET == Path("/run/alpha-n/control.sock")
    state = Path(os.environ["STATE_DIRECTORY"])  # (the suite's, see conftest)
    assert default_control_socket("sim") == state / "control.sock"
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert default_control_socket("sim") == tmp_path / "alpha-n" / "control.sock"
    if not ROBOT_SOCKET.parent.exists():  # (not on a robot running the service)
        # A client told nothing looks for the service's socket, else its user's own.
        assert client_socket_path() == ROBOT_SOCKET
        own = tmp_path / "alpha-n" / "control.sock"
        own.parent.mkdir()
        own.touch()
        assert client_socket_path() == own
    monkeypatch.setenv("RUNTIME_DIRECTORY", f"{tmp_path}/rt:/run/other")
    assert default_control_socket("robot") == tmp_path / "rt" / "control.sock"
    assert default_control_socket("sim") == tmp_path / "rt" / "control.sock"


def test_the_config_keys(monkeypatch, tmp_path):
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    sim = config({}).runtime
    assert not sim.control_api_on and sim.exits_when_done and sim.control_socket_path is None
    robot = config({"runtime": {"backend": "robot"}}).runtime
    assert robot.control_api_on and not robot.exits_when_done
    assert robot.control_socket_path == ROBOT_SOCKET
    on = config({"runtime": {"control_api": True, "control_socket": "~/x.sock"}}).runtime
    assert not on.exits_when_done and on.control_socket_path == Path.home() / "x.sock"
    off = config({"runtime": {"backend": "robot", "control_api": False}}).runtime
    assert off.control_socket_path is None and not off.exits_when_done


@pytest.mark.parametrize(("runtime", "named"), [
    ('control_api = true\nexit_when_done = true', "runtime.exit_when_done: true does not go "
                                                  "with control_api = true"),
    ('control_socket = ""', "runtime.control_socket: "),
    ('control_api = "yes"', "runtime.control_api: must be true or false"),
])
def test_control_keys_that_are_wrong(tmp_path, capsys, runtime, named):
    path = tmp_path / "c.toml"
    path.write_text(f'extends = {json.dumps(str(REPO / "config.toml"))}\n[runtime]\n'
                    f"{runtime}\n")
    code, _, err = cli(capsys, "check-config", str(path))
    assert code == exit_codes.USAGE and named in err, err


# ----------------------------------------------------------------------- alpha-n run


def _run_config(folder: Path, socket_path: Path) -> Path:
    path = folder / "c.toml"
    path.write_text("\n".join([
        f"extends = {json.dumps(str(REPO / 'config.toml'))}", "[runtime]",
        "control_api = true", f"control_socket = {json.dumps(str(socket_path))}",
        f"state_dir = {json.dumps(str(folder / 'state'))}"]) + "\n")
    return path


def test_run_with_the_api_stays_up_at_real_time_pace_and_removes_its_socket(tmp_path):
    sock = tmp_path / "rt" / "control.sock"
    cfg = _run_config(tmp_path, sock)
    proc = subprocess.Popen([sys.executable, "-m", "alpha_n_daemon", "run", "--config",
                             str(cfg), "--log-format", "json"], stdout=subprocess.PIPE,
                            text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        for raw in proc.stdout:
            if json.loads(raw)["event"] == "queue_waiting":  # the config's mission is done
                break
        info = os.stat(sock)
        assert stat.S_ISSOCK(info.st_mode) and stat.S_IMODE(info.st_mode) == 0o660
        status = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "missions",
                                 "--config", str(cfg), "--json"], capture_output=True,
                                text=True, cwd=REPO, timeout=60)
        assert status.returncode == 0, status.stderr
        doc = json.loads(status.stdout)
        assert doc["state"] == "idle"
        assert [(m["origin"], m["status"]) for m in doc["finished"]] == [
            ("config", "completed")]
        cpu, wall = cpu_over(proc.pid, 0.3, 1.5)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert cpu < 0.2 * wall  # waiting for commands, not racing the virtual clock
    assert proc.returncode == 0
    assert json.loads(rest.splitlines()[-1])["event"] == "daemon_stopped"
    assert not sock.exists()


def test_run_refuses_a_socket_path_that_is_not_a_socket(tmp_path, capsys):
    sock = tmp_path / "control.sock"
    sock.write_text("not a socket")
    cfg = _run_config(tmp_path, sock)
    proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "run", "--config",
                           str(cfg), "--log-format", "json"], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    assert proc.returncode == exit_codes.USAGE
    one_line(proc.stderr, f"control socket {sock}: a file that is not a socket")
    assert "daemon_started" not in proc.stdout and sock.read_text() == "not a socket"
    code, out, _ = cli(capsys, "check-config", str(cfg))
    assert code == 0 and out.rstrip().endswith(f"; control API on {sock}")
