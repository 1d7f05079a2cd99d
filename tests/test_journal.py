"""The mission journal (runtime/journal.py) and `alpha-n report` (journal_report.py).

A simulated mission through the real daemon, its journal in a tmp dir: `alpha-n report
--json` is the `--report` file, to the byte, and the transitions alone rebuild what the
mission machine reported. The loop never waits on the journal's disk. A writer killed with
SIGKILL at random moments leaves a journal whose committed records are all there, intact;
the next start marks the mission it left running as interrupted. A damaged journal or one
from a newer alpha-n is one line and exit 2.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest
import structlog

import alpha_n_daemon.runtime.journal as journal_module
from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import MissionConfig, load_config
from alpha_n_daemon.journal_report import (
    FOLDED_FIELDS,
    JournalReader,
    folded_result,
    mission_result,
)
from alpha_n_daemon.runtime.journal import (
    JOURNAL_FILE,
    SCHEMA_VERSION,
    Journal,
    JournalError,
    default_state_dir,
    journal_path,
)
from alpha_n_daemon.runtime.resume import CHECKPOINT_FILE, SIM_WORLD_FILE
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from tests.cli_helpers import cli
from tests.sim.harness import RELIABLE_SIM, config

REPO = Path(__file__).resolve().parents[1]
#: a short delivery (a 5 s wait): the in-process daemons
SHORT = {"missions": [{"source": "A", "destination": "F", "wait_s": 5.0}]}
MISSION = MissionConfig(source="A", destination="F")


def one_line_error(err: str, *named: str) -> None:
    assert err.startswith("error: journal ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for text in named:
        assert text in err, (text, err)


def config_file(folder: Path, *lines: str) -> Path:
    path = folder / "c.toml"
    path.write_text("\n".join([f"extends = {json.dumps(str(REPO / 'config.toml'))}",
                               "[runtime]", f"state_dir = {json.dumps(str(folder / 'state'))}",
                               *lines]) + "\n")
    return path


def run_virtual(daemon: Daemon) -> int:
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(daemon.run())


@pytest.fixture
def daemon_cli() -> Iterator[None]:
    """`alpha-n run` in this process: it leaves SIGINT/SIGTERM ignored and structlog set
    for the daemon; both are put back."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    logging = structlog.get_config()
    yield
    structlog.configure(**logging)
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


# --------------------------------------------------------------------------- a real run


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """The shipped config's mission (in simulation: a node tag missed and found again,
    side probes) by `alpha-n run` as a process, its journal in a tmp dir: (the state
    directory, the config, the report)."""
    folder = tmp_path_factory.mktemp("shipped")
    cfg = config_file(folder)
    report = folder / "r.json"
    proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "run", "--config", str(cfg),
                           "--report", str(report), "--log-format", "json"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return folder / "state", cfg, report


def test_report_json_is_the_run_report_to_the_byte(shipped_run, capsys) -> None:
    state, cfg, report = shipped_run
    # the journal, its lock, and the pose checkpoints a restart starts from (resume.py)
    assert sorted(p.name for p in state.iterdir()) == sorted(
        [JOURNAL_FILE, JOURNAL_FILE + ".lock", CHECKPOINT_FILE, SIM_WORLD_FILE])
    code, out, err = cli(capsys, "report", "--json", "--config", str(cfg))
    assert code == 0, err
    assert out == report.read_text()
    assert json.loads(out) == json.loads(report.read_text())
    assert cli(capsys, "report", "--json", "--state-dir", str(state))[1] == out


def test_the_transitions_alone_rebuild_the_mission(shipped_run) -> None:
    state, _, report = shipped_run
    (expected,) = json.loads(report.read_text())["missions"]
    with JournalReader(state / JOURNAL_FILE) as reader:
        run = reader.last_run()
        assert run is not None and run.exit_code == 0 and run.finished_wall is not None
        (mission,) = reader.missions(run.id)
        transitions = reader.transitions(mission.id)
    assert mission.id == expected["mission_id"] and mission.state == "completed"
    assert mission.origin == "config" and mission.started_wall is not None
    assert [t.seq for t in transitions] == list(range(1, len(transitions) + 1))
    states = [t.name for t in transitions if t.kind == "state"]
    assert states == ["queued", "running", "completed"]
    events = [t.name for t in transitions if t.kind == "event"]
    assert events[0] == "mission_started" and events[-1] == "mission_completed"
    assert {"route_planned", "node_verified", "delivered"} <= set(events)
    # (queued at the journal's open, before the loop runs: no loop clock)
    assert transitions[0].name == "queued" and transitions[0].loop_t is None
    times = [t.loop_t for t in transitions[1:]]
    assert all(a <= b for a, b in zip(times, times[1:], strict=False))
    assert asdict(mission_result(mission, transitions)) == expected
    folded = asdict(folded_result(mission, transitions))
    assert {k: folded[k] for k in FOLDED_FIELDS} == {k: expected[k] for k in FOLDED_FIELDS}


def test_report_human_and_one_mission(shipped_run, capsys) -> None:
    state, _, report = shipped_run
    (expected,) = json.loads(report.read_text())["missions"]
    code, out, _ = cli(capsys, "report", "--state-dir", str(state))
    assert code == 0
    assert f"mission {expected['mission_id']}: A -> F" in out and ": completed" in out
    assert "route: " + " ".join(expected["route"]) in out
    assert "transitions:" not in out
    code, out, _ = cli(capsys, "report", "--state-dir", str(state), "--mission", "1")
    assert code == 0 and "transitions:" in out and "node_verified" in out
    code, out, _ = cli(capsys, "report", "--state-dir", str(state), "--mission",
                       expected["mission_id"], "--json")
    assert code == 0
    assert json.loads(out) == json.loads(report.read_text())  # its only mission
    code, _, err = cli(capsys, "report", "--state-dir", str(state), "--mission", "7-nope")
    assert code == exit_codes.USAGE
    one_line_error(err, str(state / JOURNAL_FILE), "no mission '7-nope'")


def test_report_without_a_journal_is_one_line(tmp_path, capsys) -> None:
    code, _, err = cli(capsys, "report", "--state-dir", str(tmp_path))
    assert code == exit_codes.USAGE
    one_line_error(err, str(tmp_path / JOURNAL_FILE), "no such file")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- never blocking


def test_a_stuck_disk_does_not_hold_up_the_daemon(tmp_path) -> None:
    """The journal's writer is stuck (a disk that does not answer) until the daemon's
    shutdown: the whole mission runs meanwhile, the same mission as with no journal;
    the shutdown's flush then commits every record."""
    cfg = config(RELIABLE_SIM, SHORT)
    journal = Journal.open(tmp_path / JOURNAL_FILE)
    release = threading.Event()
    real_commit, real_finished = journal._commit, journal.run_finished
    at_the_end: dict[str, int] = {}

    def stuck(conn: sqlite3.Connection, writes: list) -> None:
        assert release.wait(60), "never released"
        real_commit(conn, writes)

    def finished(extra: dict[str, Any]) -> None:
        at_the_end.update(committed=journal.committed, pending=journal.pending)
        real_finished(extra)
        release.set()

    journal._commit = stuck  # type: ignore[method-assign]
    journal.run_finished = finished  # type: ignore[method-assign]
    assert run_virtual(Daemon(cfg, tmp_path / "r.json", journal=journal)) == exit_codes.OK
    assert at_the_end["committed"] == 0 and at_the_end["pending"] > 20
    assert journal.failed == 0 and journal.committed > at_the_end["pending"]
    report = (tmp_path / "r.json").read_text()
    with JournalReader(tmp_path / JOURNAL_FILE) as reader:
        run = reader.last_run()
        assert run is not None and run.exit_code == exit_codes.OK
        (mission,) = reader.missions(run.id)
        assert mission.report == json.loads(report)["missions"][0]
    # the journal changes nothing the mission does (virtual time: deterministic)
    assert run_virtual(Daemon(cfg, tmp_path / "plain.json")) == exit_codes.OK
    plain, journaled = (json.loads(p.read_text()) for p in (tmp_path / "plain.json",
                                                             tmp_path / "r.json"))
    for doc in (plain, journaled):
        doc["missions"][0].pop("mission_id")
    assert journaled == plain


def test_the_loop_keeps_its_period_while_the_journal_is_slow(tmp_path) -> None:
    """A real-time loop ticking every 5 ms hands the journal 20 records a tick while each
    commit takes 100 ms: the ticks stay on time, the writer falls behind, and the flush at
    the end commits everything."""
    journal = Journal.open(tmp_path / JOURNAL_FILE)
    real_commit = journal._commit

    def slow(conn: sqlite3.Connection, writes: list) -> None:
        time.sleep(0.1)
        real_commit(conn, writes)

    journal._commit = slow  # type: ignore[method-assign]
    journal.mission_queued("1-slow", 0, MISSION)
    journal.mission_started("1-slow", 0.0)

    async def ticks() -> tuple[list[float], list[float], int]:
        loop = asyncio.get_running_loop()
        late, spent, behind = [], [], 0
        due = loop.time()
        for i in range(100):
            due += 0.005
            await asyncio.sleep(max(0.0, due - loop.time()))
            late.append(loop.time() - due)
            t0 = time.perf_counter()
            for k in range(20):
                journal.event("1-slow", "tick", "info", {"i": i, "k": k}, loop.time())
            spent.append(time.perf_counter() - t0)
            behind = max(behind, journal.pending)
        return late, spent, behind

    late, spent, behind = asyncio.run(ticks())
    assert behind > 200  # the writer was ten ticks and more behind ...
    # ... and the ticks did not wait for it: a commit takes 0.1 s, so a loop that waited
    # would be that late on every tick. (A few late ticks: a loaded machine's scheduler.)
    assert sum(lag > 0.05 for lag in late) <= 3 and sorted(late)[50] < 0.01
    assert sum(s > 0.02 for s in spent) <= 3 and sorted(spent)[50] < 0.005
    assert journal.close(30.0) and journal.committed == 4 + 2000 and journal.failed == 0
    with JournalReader(tmp_path / JOURNAL_FILE) as reader:
        assert len(reader.transitions("1-slow")) == 2 + 2000


# --------------------------------------------------------------------------- SIGKILL


WRITER = """
import hashlib, sys, time, types
from alpha_n_daemon.runtime.journal import Journal

path, mission_id = sys.argv[1], sys.argv[2]
journal = Journal.open(path, on_commit=lambda n: print(n, flush=True))
mission = types.SimpleNamespace(source="A", destination="F", wait_s=120.0,
                                return_to_source=True, start_heading=None)
journal.mission_queued(mission_id, 0, mission)
journal.mission_started(mission_id, 0.0)
i = 0
while True:
    i += 1
    blob = hashlib.sha256(str(i).encode()).hexdigest() * (1 + i % 7)
    journal.event(mission_id, "tick", "info", {"i": i, "blob": blob}, float(i))
    if journal.pending > 2000:
        time.sleep(0.0005)
"""


def _blob(i: int) -> str:
    return hashlib.sha256(str(i).encode()).hexdigest() * (1 + i % 7)


def _write_until_killed(path: Path, mission_id: str, delay_s: float) -> int:
    """A writer in a tight loop, SIGKILLed `delay_s` after its first commit: how many
    records it was told were committed."""
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), mission_id],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.strip().isdigit(), proc.stderr.read() if proc.stderr else first
        time.sleep(delay_s)
        proc.kill()
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGKILL
    told = [int(line) for line in (first + rest).splitlines() if line.strip().isdigit()]
    return told[-1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sigkill_at_a_random_moment_keeps_every_committed_transition(tmp_path, seed) -> None:
    rng = random.Random(seed)
    path = tmp_path / JOURNAL_FILE
    for kill in range(2):  # twice on the same file: the second run appends to the first
        mission_id = f"{kill + 1}-seed{seed}"
        told = _write_until_killed(path, mission_id, rng.uniform(0.01, 0.4))
        with JournalReader(path) as reader:
            (integrity,) = reader._conn.execute("PRAGMA integrity_check").fetchone()
            assert integrity == "ok"
            mission = reader.mission(mission_id)
            assert mission is not None and mission.state == "running"
            transitions = reader.transitions(mission_id)
        # the records: the mission, queued, started, running, then one per event
        assert len(transitions) >= told - 2 > 0
        assert [t.seq for t in transitions] == list(range(1, len(transitions) + 1))
        assert [t.name for t in transitions[:2]] == ["queued", "running"]
        for t in transitions[2:]:
            i = t.seq - 2
            assert (t.name, t.loop_t, t.fields) == ("tick", float(i), {"i": i, "blob": _blob(i)})
        restart = Journal.open(path)  # the daemon's next start
        assert [m.mission_id for m in restart.interrupted] == [mission_id]
        assert restart.close()
        with JournalReader(path) as reader:
            last = reader.transitions(mission_id)[-1]
            assert mission_id == reader.mission(mission_id).id  # type: ignore[union-attr]
            assert reader.mission(mission_id).state == "interrupted"  # type: ignore[union-attr]
        assert (last.seq, last.kind, last.name) == (len(transitions) + 1, "state", "interrupted")
        assert last.fields["found_by_run"] == restart.run_id


def test_a_daemon_killed_mid_mission_leaves_it_interrupted_at_the_next_start(
        tmp_path, capsys) -> None:
    """`alpha-n run` (real time) SIGKILLed while it drives; the next start marks the
    mission interrupted, and `alpha-n report` shows what it had done."""
    cfg = config_file(tmp_path, "[simulation]", 'time = "real"')
    path = tmp_path / "state" / JOURNAL_FILE
    proc = subprocess.Popen([sys.executable, "-m", "alpha_n_daemon", "run", "--config",
                             str(cfg), "--log-format", "json"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        mission = None
        while time.monotonic() < deadline:  # until it has verified the source's tag
            time.sleep(0.2)
            if not path.exists():
                continue
            with JournalReader(path) as reader:
                run = reader.last_run()
                missions = reader.missions(run.id) if run else []
                if missions and any(t.name == "node_verified"
                                    for t in reader.transitions(missions[0].id)):
                    mission = missions[0]
                    break
        assert mission is not None, "the mission did not start"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    restart = Journal.open(path)
    assert [m.mission_id for m in restart.interrupted] == [mission.id]
    restart.close()
    code, out, _ = cli(capsys, "report", "--config", str(cfg))  # the last run: the restart
    assert code == 0
    assert f"mission {mission.id} of run {mission.run_id} was found unfinished" in out
    code, out, _ = cli(capsys, "report", "--config", str(cfg), "--mission", mission.id)
    assert code == 0 and ": interrupted (rebuilt from its transitions)" in out
    code, out, _ = cli(capsys, "report", "--config", str(cfg), "--mission", mission.id,
                       "--json")
    (m,) = json.loads(out)["missions"]
    assert m["status"] == "failed" and m["failure"].startswith("interrupted: ")
    assert m["visited"][:1] == ["A"] and m["sim_time_s"] > 0
    assert "map" in json.loads(out)  # recorded at the start


def test_an_interrupted_mission_is_marked_once(tmp_path, capsys) -> None:
    path = tmp_path / JOURNAL_FILE
    journal = Journal.open(path)
    journal.mission_queued("1-a", 0, MISSION)
    journal.mission_queued("2-b", 1, MissionConfig(source="F", destination="A"))
    journal.mission_started("1-a", 10.0)
    journal.event("1-a", "route_planned", "info", {"route": ["A", "D", "E", "F"]}, 11.0)
    journal.event("1-a", "node_verified", "info", {"node": "D"}, 20.5)
    assert journal.close()  # and then nothing: the daemon died without finishing it
    again = Journal.open(path)
    assert [(m.mission_id, m.run_id) for m in again.interrupted] == [("1-a", journal.run_id)]
    again.close()
    assert Journal.open(path).interrupted == []  # marked once: the third start finds none
    with JournalReader(path) as reader:
        first, second = reader.missions(journal.run_id)
        result = mission_result(first, reader.transitions(first.id))
    assert (first.state, second.state) == ("interrupted", "queued")  # resume: issue 14.2
    assert result.status == "failed" and result.failure is not None
    assert result.failure.startswith("interrupted: ")
    assert (result.route, result.visited, result.sim_time_s) == (["A", "D", "E", "F"], ["D"],
                                                                 10.5)
    code, out, _ = cli(capsys, "report", "--state-dir", str(tmp_path), "--mission", "1-a")
    assert code == 0 and "failure: interrupted: the daemon ended without finishing it" in out


# --------------------------------------------------------------------------- bad journals


def _damage(path: Path, how: str) -> None:
    if how == "random bytes":
        path.write_bytes(random.Random(0).randbytes(8192))
        return
    if how == "header":
        Journal.open(path).close()
        data = bytearray(path.read_bytes())
        data[:16] = b"not a db header!"
        path.write_bytes(bytes(data))
        return
    conn = sqlite3.connect(path)
    if how == "another program's database":
        conn.execute("CREATE TABLE things (x)")
    elif how == "newer schema":
        conn.close()
        Journal.open(path).close()
        conn = sqlite3.connect(path)
        conn.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    conn.commit()
    conn.close()


@pytest.mark.parametrize(("how", "why"), [
    ("random bytes", "file is not a database"),
    ("header", "file is not a database"),
    ("another program's database", "not an alpha-n journal"),
    ("newer schema", f"schema version {SCHEMA_VERSION + 1} is newer than this alpha-n"),
])
def test_a_damaged_or_newer_journal_is_one_line_and_exit_2(tmp_path, capsys, daemon_cli,
                                                           how, why) -> None:
    cfg = config_file(tmp_path)
    path = tmp_path / "state" / JOURNAL_FILE
    path.parent.mkdir()
    _damage(path, how)
    before = path.read_bytes()
    with pytest.raises(JournalError) as info:
        Journal.open(path)
    assert str(path) in str(info.value) and why in str(info.value)
    assert "\n" not in str(info.value)
    code, _, err = cli(capsys, "report", "--config", str(cfg))
    assert code == exit_codes.USAGE
    one_line_error(err, str(path), why)
    code, out, err = cli(capsys, "run", "--config", str(cfg))
    assert code == exit_codes.USAGE
    one_line_error(err, str(path), why)
    assert "daemon_started" not in out
    assert path.read_bytes() == before  # left as it was, for whoever looks into it


def test_one_daemon_per_journal(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(journal_module, "LOCK_WAIT_S", 0.1)  # (for a daemon still exiting)
    first = Journal.open(tmp_path / JOURNAL_FILE)
    try:
        with pytest.raises(JournalError, match=rf"in use by another alpha-n daemon \(pid "
                                               rf"{os.getpid()}\)"):
            Journal.open(tmp_path / JOURNAL_FILE)
    finally:
        first.close()
    Journal.open(tmp_path / JOURNAL_FILE).close()  # free again


# --------------------------------------------------------------------------- where


def test_where_the_journal_lives(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/alpha-n")
    assert default_state_dir() == default_state_dir("robot") == Path("/var/lib/alpha-n")
    monkeypatch.setenv("STATE_DIRECTORY", "/srv/a:/srv/b")
    assert default_state_dir() == Path("/srv/a")
    monkeypatch.delenv("STATE_DIRECTORY")
    assert default_state_dir("robot") == Path("/var/lib/alpha-n")
    monkeypatch.setenv("XDG_STATE_HOME", "/x/state")
    assert default_state_dir() == Path("/x/state/alpha-n")
    monkeypatch.setenv("XDG_STATE_HOME", "relative")  # not absolute: ignored (XDG spec)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert default_state_dir() == tmp_path / ".local" / "state" / "alpha-n"
    assert journal_path("~/j") == tmp_path / "j" / JOURNAL_FILE
    cfg = load_config(config_file(tmp_path))
    assert cfg.runtime.journal_file == tmp_path / "state" / JOURNAL_FILE
    assert load_config(config_file(tmp_path, "journal = false")).runtime.journal_file is None


def test_the_tests_keep_journals_off_home() -> None:
    home = Path.home().resolve()
    assert home not in default_state_dir().resolve().parents  # (conftest.py)
    assert home not in default_state_dir("robot").resolve().parents


def test_a_record_that_cannot_be_written_is_counted_and_the_rest_kept(tmp_path) -> None:
    journal = Journal.open(tmp_path / JOURNAL_FILE)
    journal._commit = _held(journal)  # type: ignore[method-assign]
    journal.mission_queued("1-a", 0, MISSION)
    journal.event("9-unknown", "node_verified", "info", {"node": "A"}, 1.0)  # no such mission
    journal.event("1-a", "node_verified", "info", {"node": "A"}, 2.0)
    journal._commit.release()  # type: ignore[attr-defined]  # (the failed batch: one by one)
    assert not journal.close()
    assert (journal.committed, journal.failed) == (3, 1)
    with JournalReader(tmp_path / JOURNAL_FILE) as reader:
        assert [t.name for t in reader.transitions("1-a")] == ["queued", "node_verified"]


def _held(journal: Journal) -> Any:
    """The journal's commit, held back until `.release()`: what is queued meanwhile is one
    batch."""
    gate = threading.Event()
    real = journal._commit

    def commit(conn: sqlite3.Connection, writes: list) -> None:
        gate.wait(30)
        real(conn, writes)

    commit.release = gate.set  # type: ignore[attr-defined]
    return commit


def test_a_journal_that_loses_records_is_a_fault(tmp_path) -> None:
    journal = Journal.open(tmp_path / JOURNAL_FILE)
    real_close = journal.close
    journal.close = lambda timeout_s=5.0: (real_close(timeout_s), False)[1]  # type: ignore
    daemon = Daemon(config(RELIABLE_SIM, SHORT), journal=journal)
    assert run_virtual(daemon) == exit_codes.FAULT
