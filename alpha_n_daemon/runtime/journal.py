"""The mission journal: every mission and each of its transitions, committed to SQLite as
it happens, so a SIGKILL or a power cut mid-mission still leaves a record of it.
`alpha-n report` reads it back (journal_report.py rebuilds the report from it).

One job: durable storage. The event loop never waits on the disk: each record is put on a
queue (`SimpleQueue.put`, which never blocks) and one thread owned by the journal takes
them off in batches (whatever queued up while the previous commit ran) and commits each
batch as one transaction, so a burst of records costs one sync, not one each. The loop
waits only twice: at start-up (`Journal.open`, before any task runs: the schema is checked
and what the last run left running is marked interrupted) and at shutdown (`close`: the
queue is flushed, within a time limit). The project's device workers (runtime/workers.py)
are a thread per device too, but their `call` returns a future per call; a journal record
needs no answer, and batching needs the queue.

The file is `journal.sqlite3` in the state directory (`[runtime] state_dir`; see
`default_state_dir`). One daemon at a time: the daemon holds an exclusive lock on
`journal.sqlite3.lock` beside it while it runs (readers such as `alpha-n report` take none).

Schema (version 1, in `schema_version`):

- `runs`: one row per daemon start: pid, config path, wall times, the exit code, and the
  report's run-level keys (`extra_json`: the embedded map from the start; the speed loop's
  period error and the RFID counts at the end).
- `missions`: one row per mission: its id (the report's `mission_id`), run and position in
  it, source, destination, wait_s, return_to_source, start_heading, origin (`config` or
  `submitted`), state (`queued` -> `running` -> `completed` | `failed` | `cancelled`, or
  `interrupted` when a later start finds it still running), wall times, and when the
  daemon finished it, the mission's report (`report_json`: the MissionResult, exactly as
  `alpha-n run --report` writes it).
- `transitions`: (mission, seq) in order, with the loop clock (virtual seconds in
  simulation) and the wall clock, `kind` (`state`: a change of the mission's state above;
  `event`: a MissionEvent of the mission machine, with its level), the name and its fields
  as JSON (the node verified and the correction, the route planned, the tag missed, the
  relocation found, delivered, ...). From these alone a mission that never finished is
  rebuilt (journal_report.py).

Restarts (runtime/resume.py, docs/resume.md): `alpha-n run` opens the journal with its
restart rules, and the open's transaction also decides the queue the run starts with
(`Journal.start`): after a run that did not end (no `finished_wall`: killed, crashed, power
lost), its interrupted mission carried on by `[runtime] on_restart` (a new mission whose
`queued` transition records `resumes` and what was in progress) and its never-started
missions re-queued once (`requeued_from`; the old ones `cancelled` with `requeued_as`), in
place of the config's missions; else the config's missions, queued here rather than by the
executor. Nothing in the schema changes: what a restart needs is in the transitions' JSON.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

if TYPE_CHECKING:
    from alpha_n_daemon.config import MissionConfig
    from alpha_n_daemon.mission_report import MissionResult
    from alpha_n_daemon.runtime.resume import RestartRules, StartQueue

log = structlog.get_logger("journal")

SCHEMA_VERSION = 1
JOURNAL_FILE = "journal.sqlite3"
#: on the robot backend, when systemd gives no $STATE_DIRECTORY (the unit's StateDirectory=)
ROBOT_STATE_DIR = "/var/lib/alpha-n"
#: a mission's states (the `state` transitions)
STATES = ("queued", "running", "completed", "failed", "cancelled", "interrupted")
ORIGINS = ("config", "submitted")
#: the most records committed in one transaction
MAX_BATCH = 1000
#: how long a start waits for the lock of a daemon that is still exiting
LOCK_WAIT_S = 2.0
#: why a mission still running at start-up is marked interrupted
INTERRUPTED_REASON = "the daemon ended without finishing it (killed, crashed or power lost)"

_SCHEMA = f"""
CREATE TABLE schema_version (version INTEGER NOT NULL);
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    pid INTEGER NOT NULL,
    config TEXT,
    started_wall REAL NOT NULL,
    finished_wall REAL,
    exit_code INTEGER,
    extra_json TEXT
);
CREATE TABLE missions (
    id TEXT PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    position INTEGER NOT NULL,
    source TEXT NOT NULL,
    destination TEXT NOT NULL,
    wait_s REAL NOT NULL,
    return_to_source INTEGER NOT NULL,
    start_heading TEXT,
    origin TEXT NOT NULL CHECK (origin IN {ORIGINS}),
    state TEXT NOT NULL CHECK (state IN {STATES}),
    created_wall REAL NOT NULL,
    started_wall REAL,
    updated_wall REAL NOT NULL,
    report_json TEXT
);
CREATE INDEX missions_by_run ON missions (run_id, position);
CREATE INDEX missions_by_state ON missions (state);
CREATE TABLE transitions (
    mission_id TEXT NOT NULL REFERENCES missions(id),
    seq INTEGER NOT NULL,
    loop_t REAL,
    wall_t REAL NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('state', 'event')),
    name TEXT NOT NULL,
    level TEXT,
    fields_json TEXT NOT NULL,
    PRIMARY KEY (mission_id, seq)
) WITHOUT ROWID;
"""
_TABLES = {"schema_version", "runs", "missions", "transitions"}


class JournalError(Exception):
    """The journal cannot be used: one line that names the file and why."""


def default_state_dir(backend: str = "sim") -> Path:
    """Where the journal lives when `[runtime] state_dir` is not set: systemd's
    $STATE_DIRECTORY (StateDirectory=alpha-n: /var/lib/alpha-n) when set; else on the robot
    backend /var/lib/alpha-n; else per user, $XDG_STATE_HOME/alpha-n (~/.local/state/alpha-n)."""
    systemd = os.environ.get("STATE_DIRECTORY", "")
    if systemd:
        return Path(systemd.split(":")[0])  # several directories: the first is ours
    if backend == "robot":
        return Path(ROBOT_STATE_DIR)
    xdg = os.environ.get("XDG_STATE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".local" / "state"
    return base / "alpha-n"


def journal_path(state_dir: str | os.PathLike[str] | None, backend: str = "sim") -> Path:
    """The journal file in `state_dir` (None: the default above; `~` is expanded)."""
    folder = default_state_dir(backend) if state_dir is None else \
        Path(os.fspath(state_dir)).expanduser()
    return folder / JOURNAL_FILE


def _fields_json(fields: dict[str, Any]) -> str:
    return json.dumps(fields, default=_jsonable, separators=(",", ":"))


def _jsonable(value: Any) -> Any:
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    item = getattr(value, "item", None)  # numpy scalars
    if callable(item):
        return item()
    return str(value)


def damaged_error(path: Path, exc: sqlite3.Error) -> JournalError:
    if isinstance(exc, sqlite3.DatabaseError) and not isinstance(exc, sqlite3.OperationalError):
        return JournalError(f"journal {path}: {exc} (damaged, or not an alpha-n journal): "
                            "move it aside to start a new one")
    return JournalError(f"journal {path}: {exc}")


def check_schema(conn: sqlite3.Connection, path: Path, create: bool) -> None:
    """The schema's version is ours (or, with `create`, a new file gets it)."""
    tables = {row[0] for row in conn.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not tables and create:  # a new file: the whole schema in one transaction
        conn.executescript(f"BEGIN IMMEDIATE; {_SCHEMA} "
                           f"INSERT INTO schema_version VALUES ({SCHEMA_VERSION}); COMMIT;")
        return
    if "schema_version" not in tables:
        raise JournalError(f"journal {path}: not an alpha-n journal (an SQLite database "
                           "without its schema_version table): move it aside or choose "
                           "another [runtime] state_dir")
    row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
    version = row[0] if row else None
    if not isinstance(version, int):
        raise JournalError(f"journal {path}: damaged (no schema version recorded): move it "
                           "aside to start a new one")
    if version > SCHEMA_VERSION:
        raise JournalError(f"journal {path}: schema version {version} is newer than this "
                           f"alpha-n reads (version {SCHEMA_VERSION}): upgrade alpha-n, or "
                           "move the journal aside")
    if version < SCHEMA_VERSION or not _TABLES <= tables:
        raise JournalError(f"journal {path}: damaged (schema version {version}, tables "
                           f"{sorted(tables & _TABLES)}): move it aside to start a new one")


@dataclass(frozen=True)
class Interrupted:
    """A mission the previous run left running, marked interrupted at this start."""

    mission_id: str
    run_id: int


class Journal:
    """The daemon's side: `open` it once (start-up), hand it records from the loop, `close`
    it at shutdown. Every record method returns at once; after `close` they do nothing."""

    def __init__(self, path: Path, conn: sqlite3.Connection, lock_fd: int, run_id: int,
                 interrupted: list[Interrupted],
                 on_commit: Callable[[int], None] | None = None,
                 start: StartQueue | None = None):
        self.path = path
        self.run_id = run_id
        #: missions found running at start-up (now marked interrupted)
        self.interrupted = interrupted
        #: with `open(restart=...)`: the missions this run starts with, queued in the
        #: journal already (runtime/resume.py); None: the executor queues the config's
        self.start = start
        #: called on the writer thread after each commit with the total committed so far
        self.on_commit = on_commit
        self.committed = 0  # records committed (written by the writer thread only)
        self.failed = 0  # records that could not be written
        self._conn = conn
        self._lock_fd: int | None = lock_fd
        self._queue: queue.SimpleQueue[tuple[str, tuple[Any, ...]]] = queue.SimpleQueue()
        self._seq: dict[str, int] = {}
        for entry in start.entries if start is not None else ():
            self._seq[entry.id] = 1  # its `queued` transition, written at the open
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name="alpha-n-journal",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | os.PathLike[str], config: str | None = None,
             on_commit: Callable[[int], None] | None = None,
             restart: RestartRules | None = None) -> Journal:
        """Open (or create) the journal at `path` for a new run: take the lock, check the
        schema, mark what an earlier run left running as interrupted, record the run.
        With `restart` (`alpha-n run`), in the same transaction: the queue this run starts
        with (`start`): after a run that did not end, its interrupted mission handled by
        the policy and its never-started missions re-queued; else the config's missions.
        Blocking: call it at start-up. Raises JournalError (one line, naming the file)."""
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise JournalError(f"journal {path}: cannot create {str(path.parent)!r}: "
                               f"{exc.strerror or exc}") from None
        lock_fd = _lock(path)
        try:
            conn = _connect(path)
            try:
                run_id, interrupted, start = _start_run(conn, path, config, restart)
            except BaseException:
                conn.close()
                raise
        except BaseException:
            os.close(lock_fd)
            raise
        outcomes = dict(start.outcomes) if start is not None else {}
        for gone in interrupted:
            log.warning("mission_interrupted", mission_id=gone.mission_id, run=gone.run_id,
                        journal=str(path), detail=INTERRUPTED_REASON,
                        on_restart=outcomes.get(gone.mission_id))
        if start is not None and start.continues_run is not None:
            log.warning("run_carried_on", run=run_id, continues_run=start.continues_run,
                        missions=[e.id for e in start.entries], held=start.hold)
        return cls(path, conn, lock_fd, run_id, interrupted, on_commit, start)

    # ------------------------------------------------------------------ records (loop side)

    def _put(self, op: str, *args: Any) -> None:
        if not self._closed:
            self._queue.put((op, args))

    def _state(self, mission_id: str, state: str, fields: dict[str, Any],
               loop_t: float | None, wall: float) -> None:
        self._put("transition", mission_id, self._next_seq(mission_id), loop_t, wall,
                  "state", state, None, _fields_json(fields))

    def _next_seq(self, mission_id: str) -> int:
        seq = self._seq.get(mission_id, 0) + 1
        self._seq[mission_id] = seq
        return seq

    def run_extra(self, extra: dict[str, Any]) -> None:
        """The report's run-level keys known so far (the map, at the start)."""
        self._put("run_extra", dict(extra))

    def mission_queued(self, mission_id: str, position: int, mission: MissionConfig,
                       origin: str = "config", loop_t: float | None = None) -> None:
        if origin not in ORIGINS:
            raise ValueError(f"origin must be one of {ORIGINS}, not {origin!r}")
        wall = time.time()
        self._put("mission", mission_id, position, mission.source, mission.destination,
                  float(mission.wait_s), mission.return_to_source, mission.start_heading,
                  origin, wall)
        self._state(mission_id, "queued",
                    {"source": mission.source, "destination": mission.destination,
                     "wait_s": mission.wait_s, "return_to_source": mission.return_to_source,
                     "start_heading": mission.start_heading, "origin": origin,
                     "position": position}, loop_t, wall)

    def mission_started(self, mission_id: str, loop_t: float) -> None:
        wall = time.time()
        self._put("started", mission_id, wall)
        self._state(mission_id, "running", {}, loop_t, wall)

    def event(self, mission_id: str, name: str, level: str, fields: dict[str, Any],
              loop_t: float) -> None:
        """One MissionEvent. Its fields are serialized here, on the caller's thread: the
        record is what they were at the event, whatever changes them later."""
        self._put("transition", mission_id, self._next_seq(mission_id), loop_t, time.time(),
                  "event", name, level, _fields_json(fields))

    def mission_finished(self, mission_id: str, state: str, result: MissionResult,
                         loop_t: float) -> None:
        """The mission is over (`completed`, `failed` or `cancelled`: stopped by the
        daemon). `result` is final (nothing changes it after the executor is done with it),
        so the writer thread serializes it, off the loop."""
        wall = time.time()
        self._put("finished", mission_id, state, result, wall)
        self._state(mission_id, state, {"status": result.status, "failure": result.failure},
                    loop_t, wall)

    def run_finished(self, extra: dict[str, Any]) -> None:
        """The run's end: the report's run-level keys; missions of this run that never
        started are cancelled."""
        self._put("run_finished", dict(extra), time.time())

    def run_exit(self, exit_code: int) -> None:
        self._put("run_exit", int(exit_code))

    @property
    def pending(self) -> int:
        """Records queued, not yet taken by the writer."""
        return self._queue.qsize()

    def close(self, timeout_s: float = 5.0) -> bool:
        """Flush and stop the writer (blocking, up to `timeout_s`: shutdown only), release
        the lock. True when everything handed over was committed. Calls after the first
        return the first one's answer."""
        if self._closed:
            return not self._thread.is_alive() and self.failed == 0
        self._closed = True
        self._queue.put(("stop", ()))
        self._thread.join(timeout_s)
        done = not self._thread.is_alive()
        if not done:
            log.error("journal_flush_timeout", journal=str(self.path), timeout_s=timeout_s,
                      pending=self.pending)
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # (a writer still stuck keeps its connection open)
            self._lock_fd = None
        if self.failed:
            log.error("journal_incomplete", journal=str(self.path), failed=self.failed,
                      committed=self.committed)
        return done and self.failed == 0

    # ------------------------------------------------------------------ the writer thread

    def _serve(self) -> None:
        conn = self._conn
        stop = False
        while not stop:
            batch = [self._queue.get()]
            while len(batch) < MAX_BATCH:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            writes = []
            for op in batch:
                if op[0] == "stop":
                    stop = True
                    break  # nothing is put after "stop"
                writes.append(op)
            if writes:
                self._commit(conn, writes)
        conn.close()

    def _commit(self, conn: sqlite3.Connection, writes: list[tuple[str, tuple[Any, ...]]]) -> None:
        try:
            with _transaction(conn):
                for op, args in writes:
                    _WRITERS[op](conn, self.run_id, *args)
        except Exception as exc:  # noqa: BLE001 - the writer must outlive a bad record
            # One bad record must not take the batch with it: each one on its own. (The
            # first failures are logged; a dead disk would fill the log. close() counts.)
            if self.failed < 100:
                log.error("journal_write_failed", journal=str(self.path),
                          error=f"{type(exc).__name__}: {exc}", records=len(writes))
            for op, args in writes:
                try:
                    with _transaction(conn):
                        _WRITERS[op](conn, self.run_id, *args)
                except Exception:  # noqa: BLE001 - counted, and in the log above
                    self.failed += 1
                else:
                    self._committed(1)
        else:
            self._committed(len(writes))

    def _committed(self, count: int) -> None:
        self.committed += count
        if self.on_commit is not None:
            self.on_commit(self.committed)


# ---------------------------------------------------------------------- SQL


def _lock(path: Path) -> int:
    lock_path = path.with_name(path.name + ".lock")
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
    except OSError as exc:
        raise JournalError(f"journal {path}: cannot open its lock file: "
                           f"{exc.strerror or exc}") from None
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except OSError:
            if time.monotonic() < deadline:
                time.sleep(0.05)
                continue
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise JournalError(f"journal {path}: in use by another alpha-n daemon (pid "
                               f"{holder}); one daemon per state_dir") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _connect(path: Path) -> sqlite3.Connection:
    try:
        # isolation_level=None: no implicit transactions, ours are explicit (BEGIN IMMEDIATE)
        conn = sqlite3.connect(path, timeout=5.0, isolation_level=None,
                               check_same_thread=False)  # opened here, used by the writer
    except sqlite3.Error as exc:
        raise damaged_error(path, exc) from None
    try:
        check_schema(conn, path, create=True)  # first: nothing else touches a foreign file
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise JournalError(f"journal {path}: its file system cannot hold a WAL-mode "
                               f"SQLite database (journal_mode is {mode!r})")
        # FULL, not NORMAL: in WAL mode NORMAL syncs only at checkpoints, so a power cut can
        # roll back the last commits (a SIGKILL cannot: they are in the OS's cache). A
        # committed transition must survive the power cut it is there to explain, and the
        # writer batches whatever queued up meanwhile into one commit: one sync per batch.
        conn.execute("PRAGMA synchronous = FULL")
        conn.execute("PRAGMA foreign_keys = ON")
    except sqlite3.Error as exc:
        conn.close()
        raise damaged_error(path, exc) from None
    except BaseException:
        conn.close()
        raise
    return conn


@contextlib.contextmanager
def _transaction(conn: sqlite3.Connection) -> Iterator[None]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            with contextlib.suppress(sqlite3.Error):  # the error raised says what went wrong
                conn.execute("ROLLBACK")
        raise


def _start_run(conn: sqlite3.Connection, path: Path, config: str | None,
               restart: RestartRules | None = None
               ) -> tuple[int, list[Interrupted], StartQueue | None]:
    now = time.time()
    start = None
    try:
        with _transaction(conn):
            previous = conn.execute("SELECT id, finished_wall FROM runs ORDER BY id DESC "
                                    "LIMIT 1").fetchone()
            cur = conn.execute("INSERT INTO runs (pid, config, started_wall) VALUES (?, ?, ?)",
                               (os.getpid(), config, now))
            run_id = cur.lastrowid
            assert run_id is not None
            running = conn.execute("SELECT id, run_id FROM missions WHERE state = 'running' "
                                   "ORDER BY run_id, position").fetchall()
            interrupted = [Interrupted(m, r) for m, r in running]
            outcomes: dict[str, dict[str, Any]] = {}
            if restart is not None:
                crashed = previous is not None and previous[1] is None
                start, outcomes = _carry_over(conn, run_id, now, restart, interrupted,
                                              previous[0] if crashed else None)
            for gone in interrupted:
                seq = conn.execute("SELECT coalesce(max(seq), 0) + 1 FROM transitions "
                                   "WHERE mission_id = ?", (gone.mission_id,)).fetchone()[0]
                conn.execute("UPDATE missions SET state = 'interrupted', updated_wall = ? "
                             "WHERE id = ?", (now, gone.mission_id))
                outcome = outcomes.get(gone.mission_id, {})
                reason = INTERRUPTED_REASON + (f"; {outcome['outcome']}" if outcome else "")
                _insert_transition(conn, run_id, gone.mission_id, seq, None, now, "state",
                                   "interrupted", None, _fields_json(
                                       {"reason": reason, "found_by_run": run_id,
                                        **{k: v for k, v in outcome.items()
                                           if k != "outcome"}}))
    except sqlite3.Error as exc:
        raise damaged_error(path, exc) from None
    return run_id, interrupted, start


def _carry_over(conn: sqlite3.Connection, run_id: int, now: float, rules: RestartRules,
                interrupted: list[Interrupted], continues: int | None
                ) -> tuple[StartQueue, dict[str, dict[str, Any]]]:
    """The queue a start with `rules` begins with, written as this run's missions (inside
    the open's transaction). After a run that did not end (`continues`): each interrupted
    mission by the policy (resume / return_to_source: a new mission of this run that
    carries it on, first; abandon: none, the queue held), then the missions queued and
    never started (each re-queued once: the old one `cancelled` with `requeued_as`); the
    config's missions are not queued again. Else the config's missions. Returns the queue
    and, per interrupted mission, what its `interrupted` transition records."""
    from alpha_n_daemon.config import ConfigError
    from alpha_n_daemon.runtime import resume

    start = resume.StartQueue(continues_run=continues, checkpoint=rules.checkpoint)
    outcomes: dict[str, dict[str, Any]] = {}
    columns = "id, source, destination, wait_s, return_to_source, start_heading, origin"

    def carried(row: tuple[Any, ...]) -> tuple[MissionConfig | None, str]:
        raw = {"source": row[1], "destination": row[2], "wait_s": float(row[3]),
               "return_to_source": bool(row[4]), "start_heading": row[5]}
        try:
            return rules.check(raw), ""
        except ConfigError as exc:
            return None, "; ".join(str(p) for p in exc.problems)

    def add(mission: MissionConfig, origin: str, extra: dict[str, Any],
            plan: resume.ResumePlan | None = None, requeued_from: str | None = None) -> str:
        position = len(start.entries)
        mission_id = resume.new_mission_id(position)
        _insert_mission(conn, run_id, mission_id, position, mission.source,
                        mission.destination, float(mission.wait_s), mission.return_to_source,
                        mission.start_heading, origin, now)
        _insert_transition(conn, run_id, mission_id, 1, None, now, "state", "queued", None,
                           _fields_json({"source": mission.source,
                                         "destination": mission.destination,
                                         "wait_s": mission.wait_s,
                                         "return_to_source": mission.return_to_source,
                                         "start_heading": mission.start_heading,
                                         "origin": origin, "position": position, **extra}))
        start.entries.append(resume.StartEntry(mission_id, position, mission, origin, now,
                                               plan, requeued_from))
        return mission_id

    def steps_of(mission_id: str) -> list[resume.Step]:
        return [resume.Step(kind, name, loop_t, wall_t, json.loads(text))
                for kind, name, loop_t, wall_t, text in conn.execute(
                    "SELECT kind, name, loop_t, wall_t, fields_json FROM transitions "
                    "WHERE mission_id = ? ORDER BY seq", (mission_id,))]

    def carry_on(old_id: str, mission: MissionConfig, origin: str, policy: str) -> str:
        """A new mission of this run that carries `old_id` on (resume.plan_resume)."""
        checkpoint = rules.checkpoint
        crash_t = checkpoint.t if checkpoint is not None and \
            checkpoint.mission == old_id else None
        progress = resume.progress_of(steps_of(old_id), crash_t)
        plan = resume.plan_resume(old_id, progress, policy, float(mission.wait_s),
                                  checkpoint)
        return add(mission, origin, {"resumes": old_id, "on_restart": policy,
                                     **plan.fields()}, plan=plan)

    for gone in interrupted:
        row = conn.execute(f"SELECT {columns} FROM missions WHERE id = ?",
                           (gone.mission_id,)).fetchone()
        mission, problem = carried(row)
        policy = rules.policy
        if problem:
            outcomes[gone.mission_id] = {"on_restart": policy, "outcome": (
                f"not carried on: it does not fit this config ({problem})")}
            continue
        assert mission is not None
        if policy == "abandon":
            outcomes[gone.mission_id] = {"on_restart": policy, "outcome": (
                "abandoned (on_restart = abandon): the robot was left where it stood")}
            start.hold = (f"mission {gone.mission_id} was abandoned after a restart "
                          "(on_restart = abandon): the robot stands where it stopped")
            continue
        new_id = carry_on(gone.mission_id, mission, row[6], policy)
        outcomes[gone.mission_id] = {"on_restart": policy, "resumed_as": new_id,
                                     "outcome": f"on_restart = {policy}: carried on as "
                                                f"mission {new_id} of run {run_id}"}
    start.outcomes = [(m, o["outcome"]) for m, o in outcomes.items()]
    if continues is None and not interrupted:
        for mission in rules.missions:
            add(mission, "config", {})
        return start, outcomes
    never = conn.execute(f"SELECT {columns} FROM missions WHERE state = 'queued' AND "
                         "run_id < ? ORDER BY run_id, position", (run_id,)).fetchall()
    for row in never:
        mission, problem = carried(row)
        if mission is not None:
            steps = steps_of(row[0])
            queued = steps[0].fields if steps and steps[0].name == "queued" else {}
            if "resumes" in queued:  # it was to carry on an interrupted one: it still is
                new_id = carry_on(row[0], mission, row[6], str(queued.get("on_restart",
                                                                          rules.policy)))
            else:
                new_id = add(mission, row[6], {"requeued_from": row[0]},
                             requeued_from=row[0])
            fields = {"reason": "re-queued after a restart", "requeued_as": new_id,
                      "found_by_run": run_id}
        else:
            fields = {"reason": f"not re-queued after a restart: it does not fit this "
                                f"config ({problem})", "found_by_run": run_id}
        seq = conn.execute("SELECT coalesce(max(seq), 0) + 1 FROM transitions "
                           "WHERE mission_id = ?", (row[0],)).fetchone()[0]
        _insert_transition(conn, run_id, row[0], seq, None, now, "state", "cancelled", None,
                           _fields_json(fields))
    return start, outcomes


def _insert_transition(conn: sqlite3.Connection, _run_id: int, mission_id: str, seq: int,
                       loop_t: float | None, wall: float, kind: str, name: str,
                       level: str | None, fields_json: str) -> None:
    conn.execute("INSERT INTO transitions VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                 (mission_id, seq, loop_t if loop_t is None or math.isfinite(loop_t) else None,
                  wall, kind, name, level, fields_json))
    if kind == "state":
        conn.execute("UPDATE missions SET state = ?, updated_wall = ? WHERE id = ?",
                     (name, wall, mission_id))


def _insert_mission(conn: sqlite3.Connection, run_id: int, mission_id: str, position: int,
                    source: str, destination: str, wait_s: float, return_to_source: bool,
                    start_heading: str | None, origin: str, wall: float) -> None:
    conn.execute("INSERT INTO missions (id, run_id, position, source, destination, wait_s, "
                 "return_to_source, start_heading, origin, state, created_wall, updated_wall) "
                 "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'queued', ?, ?)",
                 (mission_id, run_id, position, source, destination, wait_s,
                  int(return_to_source), start_heading, origin, wall, wall))


def _started(conn: sqlite3.Connection, _run_id: int, mission_id: str, wall: float) -> None:
    conn.execute("UPDATE missions SET started_wall = ? WHERE id = ?", (wall, mission_id))


def _finished(conn: sqlite3.Connection, _run_id: int, mission_id: str, _state: str,
              result: MissionResult, wall: float) -> None:
    conn.execute("UPDATE missions SET report_json = ?, updated_wall = ? WHERE id = ?",
                 (json.dumps(asdict(result)), wall, mission_id))


def _run_extra(conn: sqlite3.Connection, run_id: int, extra: dict[str, Any]) -> None:
    conn.execute("UPDATE runs SET extra_json = ? WHERE id = ?", (json.dumps(extra), run_id))


def _run_finished(conn: sqlite3.Connection, run_id: int, extra: dict[str, Any],
                  wall: float) -> None:
    conn.execute("UPDATE runs SET extra_json = ?, finished_wall = ? WHERE id = ?",
                 (json.dumps(extra), wall, run_id))
    never = conn.execute("SELECT id FROM missions WHERE run_id = ? AND state = 'queued'",
                         (run_id,)).fetchall()
    for (mission_id,) in never:
        seq = conn.execute("SELECT coalesce(max(seq), 0) + 1 FROM transitions "
                           "WHERE mission_id = ?", (mission_id,)).fetchone()[0]
        _insert_transition(conn, run_id, mission_id, seq, None, wall, "state", "cancelled",
                           None, _fields_json({"reason": "the daemon stopped before it "
                                                         "started"}))


def _run_exit(conn: sqlite3.Connection, run_id: int, exit_code: int) -> None:
    conn.execute("UPDATE runs SET exit_code = ? WHERE id = ?", (exit_code, run_id))


_WRITERS: dict[str, Callable[..., None]] = {
    "mission": _insert_mission,
    "transition": _insert_transition,
    "started": _started,
    "finished": _finished,
    "run_extra": _run_extra,
    "run_finished": _run_finished,
    "run_exit": _run_exit,
}
