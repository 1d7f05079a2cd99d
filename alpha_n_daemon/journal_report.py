"""The mission report as a view of the journal (runtime/journal.py): read a journal, rebuild
each mission's `MissionResult` and the report `alpha-n run --report` writes, or print it.

A mission the daemon finished carries its report in the journal, exactly as the report
file has it. One that never finished (the daemon was killed, or lost its power: the next
start marked it `interrupted`; or the daemon is still driving it) is rebuilt from its
transitions alone by `folded_result`: the routes planned, the nodes verified, the tags
missed and read, the relocations, side probes, corridors closed, code mismatches, its
status and failure; what only the executor knew at the end (trajectory, tag positions,
the simulation's truth) stays empty.
"""

from __future__ import annotations

import json
import os
import sqlite3
from dataclasses import asdict, dataclass, fields
from datetime import datetime
from pathlib import Path
from typing import Any

from alpha_n_daemon.mission_report import MissionResult, report_json
from alpha_n_daemon.runtime.journal import (
    INTERRUPTED_REASON,
    JournalError,
    check_schema,
    damaged_error,
)


@dataclass(frozen=True)
class RunRow:
    id: int
    pid: int
    config: str | None
    started_wall: float
    finished_wall: float | None
    exit_code: int | None
    extra: dict[str, Any]


@dataclass(frozen=True)
class MissionRow:
    id: str
    run_id: int
    position: int
    source: str
    destination: str
    wait_s: float
    return_to_source: bool
    start_heading: str | None
    origin: str
    state: str
    created_wall: float
    started_wall: float | None
    updated_wall: float
    report: dict[str, Any] | None


@dataclass(frozen=True)
class TransitionRow:
    mission_id: str
    seq: int
    loop_t: float | None
    wall_t: float
    kind: str
    name: str
    level: str | None
    fields: dict[str, Any]


class JournalReader:
    """Reads a journal (read-only, no lock: the daemon may be writing it meanwhile; WAL
    gives the reader the last commit). Raises JournalError for a missing, damaged or newer
    journal."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = path = Path(path)
        if not path.is_file():
            raise JournalError(f"journal {path}: no such file (no daemon has run with this "
                               "state_dir yet?)")
        uri = f"{path.resolve().as_uri()}?mode=ro"
        try:
            try:
                self._conn = sqlite3.connect(uri, uri=True, timeout=5.0)
                check_schema(self._conn, path, create=False)
            except sqlite3.OperationalError:
                # A WAL database in a directory we cannot write, with no -wal/-shm beside it
                # (the daemon is not running): nothing can change it while we read.
                if path.with_name(path.name + "-wal").exists():
                    raise
                self._conn = sqlite3.connect(uri + "&immutable=1", uri=True)
                check_schema(self._conn, path, create=False)
        except sqlite3.Error as exc:
            raise damaged_error(path, exc) from None

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> JournalReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rows(self, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
        try:
            return self._conn.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise damaged_error(self.path, exc) from None

    def runs(self) -> list[RunRow]:
        return [RunRow(i, pid, cfg, s, f, code, json.loads(extra) if extra else {})
                for i, pid, cfg, s, f, code, extra in self._rows(
                    "SELECT id, pid, config, started_wall, finished_wall, exit_code, "
                    "extra_json FROM runs ORDER BY id")]

    def run(self, run_id: int) -> RunRow | None:
        return next((r for r in self.runs() if r.id == run_id), None)

    def last_run(self) -> RunRow | None:
        runs = self.runs()
        return runs[-1] if runs else None

    _MISSION_COLUMNS = ("id, run_id, position, source, destination, wait_s, return_to_source, "
                        "start_heading, origin, state, created_wall, started_wall, "
                        "updated_wall, report_json")

    @staticmethod
    def _mission(row: tuple[Any, ...]) -> MissionRow:
        (mission_id, run_id, position, source, destination, wait_s, return_to_source,
         start_heading, origin, state, created, started, updated, report) = row
        return MissionRow(mission_id, run_id, position, source, destination, wait_s,
                          bool(return_to_source), start_heading, origin, state, created,
                          started, updated, json.loads(report) if report else None)

    def missions(self, run_id: int) -> list[MissionRow]:
        return [self._mission(r) for r in self._rows(
            f"SELECT {self._MISSION_COLUMNS} FROM missions WHERE run_id = ? ORDER BY position",
            (run_id,))]

    def mission(self, mission_id: str) -> MissionRow | None:
        rows = self._rows(f"SELECT {self._MISSION_COLUMNS} FROM missions WHERE id = ?",
                          (mission_id,))
        return self._mission(rows[0]) if rows else None

    def interrupted_by(self, run_id: int) -> list[MissionRow]:
        """Missions of earlier runs that this run found running at its start."""
        ids = [row[0] for row in self._rows(
            "SELECT mission_id FROM transitions WHERE kind = 'state' AND name = 'interrupted' "
            "AND json_extract(fields_json, '$.found_by_run') = ? ORDER BY wall_t", (run_id,))]
        return [m for m in map(self.mission, ids) if m is not None]

    def transitions(self, mission_id: str) -> list[TransitionRow]:
        return [TransitionRow(m, seq, lt, wt, kind, name, level, json.loads(text))
                for m, seq, lt, wt, kind, name, level, text in self._rows(
                    "SELECT mission_id, seq, loop_t, wall_t, kind, name, level, fields_json "
                    "FROM transitions WHERE mission_id = ? ORDER BY seq", (mission_id,))]


# ---------------------------------------------------------------------- rebuilding

#: the MissionResult fields `folded_result` rebuilds from the transitions alone
FOLDED_FIELDS = ("mission_id", "source", "destination", "route", "return_route", "visited",
                 "status", "failure", "sim_time_s", "distance_m", "tags_missed",
                 "corridor_tags_missed", "tags_expected", "tags_first_pass", "relocations",
                 "side_probes", "replans", "blocked_edges", "code_mismatches")
_RESULT_FIELDS = {f.name for f in fields(MissionResult)}


def started(mission: MissionRow) -> bool:
    """Whether the mission ever ran (the report lists those only, as `alpha-n run` does)."""
    return mission.started_wall is not None


def mission_result(mission: MissionRow, transitions: list[TransitionRow]) -> MissionResult:
    """The mission's report: the one the daemon recorded when it finished it, else rebuilt
    from its transitions."""
    if mission.report is not None:
        return MissionResult(**{k: v for k, v in mission.report.items() if k in _RESULT_FIELDS})
    return folded_result(mission, transitions)


def folded_result(mission: MissionRow, transitions: list[TransitionRow]) -> MissionResult:
    """The mission's report rebuilt from its transitions alone (FOLDED_FIELDS; the rest
    keeps MissionResult's defaults, but for `relocation_scans` and `blocked_s`, which keep
    what the events carry). One still running has status "running"."""
    r = MissionResult(mission.id, mission.source, mission.destination)
    r.status = "running" if mission.state == "running" else "failed"
    delivered = False
    verifying_source = True  # until the first route: the source's tag (not counted)
    start_t = last_t = None  # the loop clock when it started, and at its last transition
    totals: dict[str, Any] | None = None  # mission_completed's own figures
    last_missed: str | None = None
    for t in transitions:
        if t.loop_t is not None:
            if start_t is None and t.name == "running":
                start_t = t.loop_t
            last_t = t.loop_t
        f = t.fields
        if t.kind == "state":
            if t.name in ("completed", "failed", "cancelled"):
                r.status, r.failure = f.get("status", r.status), f.get("failure")
            elif t.name == "interrupted":
                r.status = "failed"
                r.failure = f"interrupted: {f.get('reason', INTERRUPTED_REASON)}"
            continue
        name = t.name
        if name == "route_planned":
            verifying_source = False
            planned = r.return_route if delivered else r.route
            if planned:
                r.replans.append(list(f["route"]))
            else:
                planned.extend(f["route"])
        elif name in ("delivered", "returning"):  # (a resumed mission may return undelivered)
            delivered = True
        elif name == "resuming":  # carried on after a restart: no source to verify
            verifying_source = False
        elif name == "node_verified":
            r.visited.append(f["node"])
            if not verifying_source:
                r.tags_expected += 1
                r.tags_first_pass += 1
        elif name == "corridor_tag_read":
            r.tags_expected += 1
            r.tags_first_pass += 1
        elif name == "corridor_tag_missed":
            r.tags_expected += 1
            r.corridor_tags_missed.append(f["tag"])
        elif name == "tag_missed":
            if not verifying_source:
                r.tags_expected += 1
            r.tags_missed.append(f["node"])
            r.relocations += 1  # each miss starts a relocation scan
            last_missed = f["node"]
        elif name == "relocated":
            if not r.visited or r.visited[-1] != f["node"]:
                r.visited.append(f["node"])
            r.relocation_scans.append({"missed": last_missed, "found": f["node"],
                                       "scan_s": f.get("scan_s"),
                                       "searched_m": f.get("searched_m")})
        elif name == "relocation_failed":
            r.relocation_scans.append(dict(f))
        elif name == "side_probe":
            r.side_probes += 1
        elif name == "corridor_closed":
            r.blocked_edges.append(list(f["corridor"]))
        elif name == "tag_code_mismatch":
            r.code_mismatches.append(f["node"])
        elif name == "path_clear":
            r.blocked_s = round(r.blocked_s + float(f.get("waited_s", 0.0)), 3)
        elif name == "mission_failed":
            r.status, r.failure = "failed", f.get("reason")
        elif name == "mission_completed":
            totals = f
    if totals is not None:
        r.sim_time_s, r.distance_m = totals["sim_time_s"], totals["distance_m"]
    elif start_t is not None and last_t is not None:
        # the state transition that ends a mission has the loop clock of its last step
        r.sim_time_s = round(last_t - start_t, 3)
    return r


def report_doc(missions: list[MissionResult], extra: dict[str, Any]) -> dict[str, Any]:
    """The document `alpha-n run --report` writes (mission_report.write_report)."""
    return {"missions": [asdict(m) for m in missions], **extra}


@dataclass(frozen=True)
class RunView:
    """One run as the journal has it."""

    run: RunRow
    missions: list[tuple[MissionRow, list[TransitionRow], MissionResult]]
    #: missions of earlier runs this run found still running (marked interrupted)
    interrupted: list[MissionRow]

    def doc(self) -> dict[str, Any]:
        return report_doc([result for mission, _, result in self.missions
                           if started(mission)], self.run.extra)


def run_view(reader: JournalReader, run: RunRow, only: str | None = None) -> RunView:
    rows = reader.missions(run.id)
    if only is not None:
        rows = [m for m in rows if m.id == only]
    missions = []
    for mission in rows:
        transitions = reader.transitions(mission.id)
        missions.append((mission, transitions, mission_result(mission, transitions)))
    return RunView(run, missions, reader.interrupted_by(run.id) if only is None else [])


def report_text(doc: dict[str, Any]) -> str:
    """The report's JSON text, as `alpha-n run --report` writes it."""
    return report_json(doc)


# ---------------------------------------------------------------------- human-readable


def _when(wall: float | None) -> str:
    if wall is None:
        return "-"
    return datetime.fromtimestamp(wall).astimezone().strftime("%Y-%m-%d %H:%M:%S")


def _nodes(nodes: list[str]) -> str:
    return " ".join(nodes) if nodes else "-"


def format_run(view: RunView, path: Path, timeline: bool = False) -> str:
    run = view.run
    if run.finished_wall is not None:
        ended = f"ended {_when(run.finished_wall)}"
        if run.exit_code is not None:
            ended += f", exit {run.exit_code}"
    else:
        ended = "not ended (still running, or killed)"
    lines = [f"run {run.id} of {path}: started {_when(run.started_wall)}, {ended}"
             + (f"; config {run.config}" if run.config else "")]
    for mission in view.interrupted:
        lines.append(f"  at its start, mission {mission.id} of run {mission.run_id} was found "
                     "unfinished: marked interrupted")
    if not view.missions:
        lines.append("  no missions")
    for mission, transitions, result in view.missions:
        lines += _format_mission(mission, transitions, result, timeline)
    return "\n".join(lines) + "\n"


def _format_mission(mission: MissionRow, transitions: list[TransitionRow],
                    r: MissionResult, timeline: bool) -> list[str]:
    ret = "and back" if mission.return_to_source else "one way"
    head = (f"mission {mission.id}: {mission.source} -> {mission.destination} ({ret}, waits "
            f"{mission.wait_s:g} s; {mission.origin}): {mission.state}")
    if not started(mission):
        return [head]
    if mission.state in ("running", "interrupted"):
        head += " (rebuilt from its transitions)"
    lines = [head]
    queued = transitions[0].fields if transitions and transitions[0].name == "queued" else {}
    if queued.get("resumes"):  # runtime/resume.py
        was = queued.get("progress") or {}
        lines.append(f"  carries on mission {queued['resumes']} after a restart (on_restart "
                     f"= {queued.get('on_restart')}; it was {was.get('phase', '?')}, "
                     f"{'delivered' if was.get('delivered') else 'not delivered'})")
    elif queued.get("requeued_from"):
        lines.append(f"  re-queued from mission {queued['requeued_from']} (never started "
                     "before a restart)")
    if r.failure:
        lines.append(f"  failure: {r.failure}")
    lines.append(f"  {r.sim_time_s:g} s (loop clock), {r.distance_m:g} m"
                 + (f", collisions {r.collisions}" if r.collisions is not None else "")
                 + (f", blocked {r.blocked_s:g} s" if r.blocked_s else ""))
    lines.append(f"  route: {_nodes(r.route)}; return: {_nodes(r.return_route)}")
    lines.append(f"  visited: {_nodes(r.visited)}")
    lines.append(f"  tags: {r.tags_first_pass}/{r.tags_expected} read on the first pass; "
                 f"missed: {_nodes(r.tags_missed)}; corridor tags missed: "
                 f"{_nodes(r.corridor_tags_missed)}")
    extras = [f"relocations {r.relocations}"]
    if r.side_probes:
        extras.append(f"side probes {r.side_probes}")
    if r.replans:
        extras.append("re-planned " + ", ".join(_nodes(p) for p in r.replans))
    if r.blocked_edges:
        extras.append("corridors closed " + ", ".join("-".join(e) for e in r.blocked_edges))
    if r.code_mismatches:
        extras.append(f"code mismatches {_nodes(r.code_mismatches)}")
    lines.append("  " + "; ".join(extras))
    if timeline:
        lines.append("  transitions:")
        start = next((t.loop_t for t in transitions if t.loop_t is not None), None)
        for t in transitions:
            at = f"{t.loop_t - start:+10.2f} s" if t.loop_t is not None and start is not None \
                else f"{_when(t.wall_t):>12}"
            shown = " ".join(f"{k}={json.dumps(v)}" for k, v in t.fields.items())
            kind = "state" if t.kind == "state" else (t.level or "event")
            lines.append(f"    {at}  {t.seq:4d}  {kind:7}  {t.name} {shown}".rstrip())
    return lines
