"""The control API against the real daemon (simulated robot, virtual time) on a real Unix
socket in a tmp dir: a mission submitted while another runs is queued behind it; cancel
(queued, running), pause and resume, the soft stop; bad requests are each a clear 4xx that
change nothing; the socket is 0660 and another user may not connect to it.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from alpha_n_daemon import exit_codes
from alpha_n_daemon.api.client import ClientError, ControlClient
from alpha_n_daemon.api.listener import ControlSocket, ControlSocketError
from alpha_n_daemon.api.schemas import MAX_BODY_BYTES
from alpha_n_daemon.journal_report import JournalReader
from tests.control_harness import (
    LONG,
    SHORT,
    DaemonThread,
    api_config,
    as_nobody,
    mission_state,
    phase,
    running_daemon,
    wait_for,
)


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[DaemonThread]:
    with running_daemon(tmp_path, journal=True) as handle:
        yield handle


def _standing_still(handle: DaemonThread, seconds: float = 0.3) -> bool:
    """The robot does not move over `seconds` of real time (paced: the clock too)."""
    first = handle.client.status()
    wait_for(lambda: handle.client.status()["clock_s"] >= first["clock_s"] + seconds,
             what="the clock to move")
    second = handle.client.status()
    moved = abs(second["pose"]["travelled_m"] - first["pose"]["travelled_m"])
    return moved < 1e-3 and abs(second["wheels"]["left_rpm"]) < 1.0


def _transitions(folder: Path, mission_id: str, until: str) -> list[str] | None:
    """The names of a mission's journaled transitions, once the last is `until`."""
    with JournalReader(folder / "journal.sqlite3") as reader:
        names = [t.name for t in reader.transitions(mission_id)]
    return names if names and names[-1] == until else None


def _journal_states(folder: Path) -> dict[str, str]:
    with JournalReader(folder / "journal.sqlite3") as reader:
        (run,) = reader.runs()
        return {m.id: m.state for m in reader.missions(run.id)}


# ----------------------------------------------------------------------- the queue


def test_a_mission_submitted_while_another_runs_is_queued_behind_it(daemon, tmp_path):
    client = daemon.client
    assert client.status()["state"] == "idle"
    first = client.submit(LONG)
    assert first["ahead"] == 0 and first["queue_held"] is False
    first_id = first["mission"]["id"]
    # under way: on a leg ("following"; "delivering" is only the moment between legs), or
    # already waiting out its hour (the simulated robot drives in virtual time)
    wait_for(lambda: phase(daemon) in ("delivering", "following", "waiting"),
             what="the first mission to drive")

    second = client.submit(SHORT)
    assert second["ahead"] == 1
    assert second["mission"]["state"] == "queued" and second["mission"]["origin"] == "submitted"
    queue = client.missions()
    assert queue["state"] == "running"
    assert queue["running"]["id"] == first_id
    assert [m["id"] for m in queue["queued"]] == [second["mission"]["id"]]
    status = client.status()
    assert status["mission"]["id"] == first_id
    assert status["mission"]["progress"]["route"] == ["A", "D", "E", "F"]
    assert status["queue"] == {"queued": 1, "next": second["mission"]["id"]}
    # (the simulated robot drives on in virtual time meanwhile: any node of its route)
    assert status["pose"]["sigma_m"] is not None and status["last_node"] in ("A", "D", "E", "F")

    # Cancelling the queued one takes it out of the queue; the running one drives on.
    cancelled = client.cancel(second["mission"]["id"])
    assert cancelled["was"] == "queued" and cancelled["mission"]["state"] == "cancelled"
    assert client.missions()["queued"] == []
    assert mission_state(daemon, first_id) == "running"
    assert client.status()["state"] == "running"


def test_cancelling_the_running_mission_stops_the_robot_and_holds_the_queue(daemon, tmp_path):
    client = daemon.client
    first = client.submit(LONG)["mission"]["id"]
    wait_for(lambda: phase(daemon) == "following", what="the robot to drive")
    second = client.submit(SHORT)["mission"]["id"]

    reply = client.cancel(first.split("-")[0])  # by its number in the run
    assert reply["was"] == "running" and reply["queue_held"] is True
    assert reply["mission"]["id"] == first and reply["mission"]["state"] == "cancelled"
    assert reply["mission"]["failure"] == "cancelled by the operator"
    status = client.status()
    assert status["state"] == "paused" and status["paused"]["by"] == "cancel"
    assert status["mission"] is None and status["wheels"]["target_left_rpm"] == 0
    wait_for(lambda: _standing_still(daemon), what="the robot to stand still")
    assert mission_state(daemon, second) == "queued"  # held: not started

    # A finished mission cannot be cancelled again.
    with pytest.raises(ClientError) as again:
        client.cancel(first)
    assert again.value.status == 409 and "already cancelled" in str(again.value)

    assert client.resume()["changed"] is True
    wait_for(lambda: mission_state(daemon, second) != "queued", what="the next mission")
    client.cancel(second)
    wait_for(lambda: _journal_states(tmp_path) == {first: "cancelled", second: "cancelled"},
             what="the journal's records")


def test_pause_holds_the_robot_where_it_stands_and_resume_goes_on(daemon, tmp_path):
    client = daemon.client
    mission = client.submit({"source": "A", "destination": "E", "wait_s": 0.0})["mission"]["id"]
    wait_for(lambda: phase(daemon) == "following", what="the robot to drive")

    reply = client.pause()
    assert reply["changed"] is True and reply["state"] == "paused"
    assert reply["mission"] == mission
    status = client.status()
    assert status["mission"]["progress"]["paused"] is True
    assert status["wheels"]["target_left_rpm"] == 0 and status["wheels"]["target_right_rpm"] == 0
    wait_for(lambda: _standing_still(daemon), what="the robot to stand still")
    held_phase = phase(daemon)
    assert _standing_still(daemon, 0.5) and phase(daemon) == held_phase
    assert client.pause()["changed"] is False  # paused already
    assert client.submit(SHORT)["queue_held"] is True

    assert client.resume()["changed"] is True
    assert client.resume()["changed"] is False
    wait_for(lambda: mission_state(daemon, mission) == "completed", what="the mission")
    done = client.mission(mission)
    assert done["status"] == "completed" and done["visited"][-1] == "A"
    names = wait_for(lambda: _transitions(tmp_path, mission, until="completed"),
                     what="the journal's records")
    assert names.index("paused") < names.index("resumed") < names.index("completed")


def test_the_soft_stop_turns_the_motors_off_cancels_and_holds(daemon, all_logs):
    client = daemon.client
    first = client.submit(LONG)["mission"]["id"]
    wait_for(lambda: phase(daemon) == "following", what="the robot to drive")
    second = client.submit(SHORT)["mission"]["id"]
    reply = client.stop()
    assert reply["state"] == "paused" and reply["paused"]["by"] == "stop"
    assert reply["stopped"]["id"] == first and reply["stopped"]["state"] == "cancelled"
    assert reply["stopped"]["failure"] == "soft stop by the operator"
    assert any(e["event"] == "motors_stopped" and "soft stop" in e["reason"]
               for e in all_logs)
    wait_for(lambda: _standing_still(daemon), what="the robot to stand still")
    assert mission_state(daemon, second) == "queued"
    assert client.stop()["stopped"] is None  # nothing running: held all the same
    client.cancel(second)


def test_config_and_submitted_missions_share_the_journaled_queue(tmp_path):
    cfg = api_config(missions=[SHORT])
    with running_daemon(tmp_path, cfg, journal=True) as handle:
        config_id = handle.client.missions()["running"]["id"]  # started at once
        submitted = handle.client.submit({"source": "A", "destination": "E", "wait_s": 0.0})
        assert submitted["ahead"] == 1
        sub_id = submitted["mission"]["id"]
        wait_for(lambda: mission_state(handle, sub_id) == "completed", what="both missions")
        queue = handle.client.missions()
        assert [(m["id"], m["origin"], m["state"]) for m in queue["finished"]] == [
            (config_id, "config", "completed"), (sub_id, "submitted", "completed")]
        assert queue["state"] == "idle"  # the daemon stays up, waiting for more
    with JournalReader(tmp_path / "journal.sqlite3") as reader:
        (run,) = reader.runs()
        rows = reader.missions(run.id)
    assert [(m.id, m.origin, m.state, m.position) for m in rows] == [
        (config_id, "config", "completed", 0), (sub_id, "submitted", "completed", 1)]


# ----------------------------------------------------------------------- bad requests


def _snapshot(client: ControlClient) -> Any:
    doc = client.missions()
    return [(m["id"], m["state"]) for part in ("finished", "queued") for m in doc[part]], \
        doc["state"], doc["paused"]


@pytest.mark.parametrize(("body", "status", "fields"), [
    (b"{not json", 400, []),
    (b"[1, 2]", 400, []),
    (b"\xff\xfe", 400, []),
    (b'"A"', 400, []),
    (json.dumps({"source": "A", "destination": "Z"}).encode(), 422, ["destination"]),
    (json.dumps({"source": "Q", "destination": "F"}).encode(), 422, ["source"]),
    (json.dumps({"source": "A", "destination": "A"}).encode(), 422, ["destination"]),
    (json.dumps({"source": "A", "destination": "F", "wait_s": "120"}).encode(), 422,
     ["wait_s"]),
    (json.dumps({"source": "A", "destination": "F", "wait_s": -1}).encode(), 422,
     ["wait_s"]),
    (b'{"source": "A", "destination": "F", "wait_s": NaN}', 422, ["wait_s"]),
    (json.dumps({"source": "A", "destination": "F", "return_to_source": 1}).encode(), 422,
     ["return_to_source"]),
    (json.dumps({"source": 7, "destination": "F", "start_heading": "up"}).encode(), 422,
     ["source", "start_heading"]),
    (json.dumps({"source": "A", "destination": "F", "speed": 2}).encode(), 422, ["speed"]),
    (json.dumps({"destination": "F"}).encode(), 422, ["source"]),
    (b"x" * (MAX_BODY_BYTES + 1), 413, []),
])
def test_a_bad_submission_is_a_clear_4xx_and_changes_nothing(daemon, body, status, fields):
    client = daemon.client
    client.submit(LONG)  # a mission runs meanwhile
    before = _snapshot(client)
    got, doc = client.raw("POST", "/missions", body)
    assert got == status, doc
    assert isinstance(doc["error"], str) and doc["error"] and "\n" not in doc["error"]
    assert [p["field"] for p in doc.get("problems", [])] == fields
    for field in fields:
        assert f"{field}: " in doc["error"]  # the one line names the field too
    assert _snapshot(client) == before


def _chunked_post(path: Path, target: str, chunks: list[bytes]) -> tuple[int, dict]:
    """A POST whose body comes in chunks, no Content-Length (as `curl -T -` sends a pipe)."""
    with socket.socket(socket.AF_UNIX) as sock:
        sock.settimeout(10.0)
        sock.connect(str(path))
        request = (f"POST {target} HTTP/1.1\r\nHost: alpha-n\r\nConnection: close\r\n"
                   "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
        try:
            sock.sendall(request.encode())
            for chunk in chunks:
                sock.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            sock.sendall(b"0\r\n\r\n")
        except (BrokenPipeError, ConnectionResetError):
            pass  # refused before the end: the reply is waiting all the same
        reply = b""
        while data := sock.recv(65536):
            reply += data
    head, _, body = reply.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


def test_a_huge_chunked_body_is_413_too(daemon):
    client = daemon.client
    before = _snapshot(client)
    got, doc = _chunked_post(daemon.socket_path, "/missions",
                             [b"{"] + [b" " * 1024] * (4 * MAX_BODY_BYTES // 1024) + [b"}"])
    assert got == 413 and "larger than" in doc["error"]
    assert _snapshot(client) == before
    # a small chunked body is read as any other
    got, doc = _chunked_post(daemon.socket_path, "/missions",
                             [b'{"source": "A", ', b'"destination": "Z"}'])
    assert got == 422 and doc["problems"][0]["field"] == "destination"


@pytest.mark.parametrize(("method", "target", "status", "says"), [
    ("GET", "/nowhere", 404, "no such endpoint"),
    ("GET", "/pause", 405, "POST"),
    ("DELETE", "/missions", 405, "allowed"),
    ("POST", "/missions/99/cancel", 404, "no mission '99'"),
    ("GET", "/missions/nope", 404, "no mission 'nope'"),
])
def test_wrong_paths_and_methods_are_json_4xx(daemon, method, target, status, says):
    before = _snapshot(daemon.client)
    got, doc = daemon.client.raw(method, target)
    assert got == status and says in doc["error"]
    assert _snapshot(daemon.client) == before


def _with_wheels(client: ControlClient) -> dict | None:
    doc = client.status()
    return doc if doc["wheels"] is not None else None  # (the speed loop's first period)


def test_the_status_has_every_part(daemon):
    doc = wait_for(lambda: _with_wheels(daemon.client), what="the wheels' state")
    assert set(doc) >= {"state", "mission", "queue", "pose", "last_node", "wheels",
                        "loop_lag_ms", "detector", "faults", "paused", "backend"}
    assert doc["backend"] == "sim" and doc["virtual_time"] is True
    assert set(doc["pose"]) >= {"x_m", "y_m", "heading_deg", "sigma_m", "sigma_heading_deg"}
    assert set(doc["wheels"]) >= {"left_rpm", "right_rpm", "target_left_rpm"}
    wait_for(lambda: daemon.client.status()["detector"]["fps"], what="a detector rate")
    assert daemon.client.status()["detector"]["fps"] > 0
    got, index = daemon.client.raw("GET", "/")
    assert got == 200 and "POST /missions" in index["endpoints"]


# ----------------------------------------------------------------------- the socket


def test_the_socket_is_0660_and_replaces_a_stale_one_but_not_a_live_one(tmp_path):
    path = tmp_path / "run" / "control.sock"  # its directory made on the way
    first = ControlSocket.bind(path)
    info = os.stat(path)
    assert stat.S_ISSOCK(info.st_mode) and stat.S_IMODE(info.st_mode) == 0o660
    assert stat.S_IMODE(os.stat(path.parent).st_mode) & 0o007 == 0
    with pytest.raises(ControlSocketError, match="in use by another daemon"):
        ControlSocket.bind(path)
    assert path.exists()  # the live one is left alone

    # A daemon killed with SIGKILL leaves its socket file: nothing listens on it.
    first.sock.close()
    second = ControlSocket.bind(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
    first.close()  # the old one's close does not remove the new one's file
    assert path.exists()
    second.close()
    assert not path.exists()
    assert os.listdir(path.parent) == []  # no temporary name left either


def test_a_file_that_is_not_a_socket_is_refused_and_kept(tmp_path):
    path = tmp_path / "control.sock"
    path.write_text("precious")
    with pytest.raises(ControlSocketError, match="not a socket"):
        ControlSocket.bind(path)
    assert path.read_text() == "precious"
    with pytest.raises(ControlSocketError, match="107 at most"):
        ControlSocket.bind(tmp_path / ("x" * 120) / "control.sock")


def _status_as_nobody(path: Path) -> str:
    """The client's answer as `nobody`: its exit code and message, or "0 answered"."""
    def ask() -> str:
        try:
            ControlClient(path, timeout_s=5.0).status()
        except ClientError as exc:
            return f"{exc.code} {exc}"
        return "0 answered"

    return as_nobody(ask)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user")
def test_another_user_may_not_use_the_socket():
    # Root is never refused by file modes, so the test becomes another user (nobody) in a
    # child process. The socket sits in a directory anyone may enter (/tmp, 0755): what
    # refuses nobody is the socket's own mode, 0660 for root's user and group; with the
    # mode opened up (0666) the same child is answered, so the mode is the whole reason.
    folder = Path(tempfile.mkdtemp(prefix="alpha-n-api-", dir="/tmp"))
    try:
        os.chmod(folder, 0o755)
        with running_daemon(folder) as handle:
            answer = _status_as_nobody(handle.socket_path)
            assert answer.startswith(f"{exit_codes.NO_ACCESS} permission denied on the "
                                     f"control socket {handle.socket_path}"), answer
            os.chmod(handle.socket_path, 0o666)
            assert _status_as_nobody(handle.socket_path) == "0 answered"
    finally:
        for name in os.listdir(folder):
            os.unlink(folder / name)
        os.rmdir(folder)


def test_the_client_says_when_no_daemon_is_running(tmp_path):
    with pytest.raises(ClientError) as missing:
        ControlClient(tmp_path / "none.sock").status()
    assert missing.value.code == exit_codes.NOT_RUNNING
    assert "no alpha-n daemon is running: no control socket at" in str(missing.value)
    stale = tmp_path / "stale.sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(stale))
    sock.close()  # bound, never listening: as a killed daemon leaves it
    with pytest.raises(ClientError) as refused:
        ControlClient(stale).status()
    assert refused.value.code == exit_codes.NOT_RUNNING
    assert "nothing listens on" in str(refused.value)
