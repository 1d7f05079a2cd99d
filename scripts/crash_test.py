"""Crash test of resume after restart (issue 14 item 2; docs/resume.md).

Each run: `alpha-n run` (a real process: `python -m alpha_n_daemon run --config ...`, the
simulated robot in virtual time) on a fresh state directory with two missions (A -> F
and back, A -> C and back), SIGKILLed at a random moment (seeded), restarted on the same
state directory (killed again with `--kills 2`, ...), and the last start left to finish.
The moment: in 1 run of 10 a random wall-clock instant of the start-up (before anything
moves: the journal being opened, the drivers built); else a random instant of the
missions' virtual time, seen by polling the daemon's pose checkpoint (runtime/resume.py),
so the kill lands on whatever the robot was doing then (driving, turning, probing a tag's
side, relocating, waiting, between missions), and mostly while the journal's writer is
committing. A moment drawn past the missions' end (the run ended first) is drawn again, on
a fresh state directory, so that every run is killed.

After every kill: the journal opens and passes SQLite's integrity check, and
`alpha-n report --json` rebuilds the killed run from it. At the end, from the journal:
every mission of the first run's queue, followed through the missions that carried it on
(`resumes`) or re-queued it (`requeued_from`), ends completed (or with the policy's
outcome), delivered once (a `delivered` transition in exactly one mission of its chain),
none twice, none lost (none left queued, running or interrupted without a successor, none
queued again from the config); the last run's `alpha-n report --json` is its `--report`
file to the byte; and the simulated robot stands at the last mission's source.

    .venv/bin/python scripts/crash_test.py [--runs 50] [--seed 0] [--kills 1]
        [--policy resume|return_to_source|abandon] [--lose-checkpoint] [--exact]
        [--workers 1] [--json OUT] [--keep DIR]

`--exact`: the daemon kills itself as its virtual clock passes the moment drawn
(EXACT_KILLER), so a kill lands on the same simulated instant on any machine; without it
the kill comes from outside, a little after the checkpoint shows the moment (how much
later depends on the machine), and may land in the middle of a journal commit.

`--lose-checkpoint`: the pose checkpoint is removed after each kill (as a power cut may
lose its last page): the restart knows only what the journal says (the last verified node,
the corridor it was on).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from alpha_n_daemon.journal_report import JournalReader  # noqa: E402
from alpha_n_daemon.runtime.journal import JOURNAL_FILE  # noqa: E402
from alpha_n_daemon.runtime.resume import (  # noqa: E402
    CHECKPOINT_FILE,
    SIM_WORLD_FILE,
    SlotFile,
)

#: the missions of every run (the robot starts on A; each mission returns to A)
MISSIONS = (("A", "F", 30.0), ("A", "C", 20.0))
#: the missions' virtual time, a little over (the kill moments are drawn in it)
VIRTUAL_S = 330.0
#: the share of kills at a random instant of the start-up, and how long that lasts (at
#: most: a start-up kill lands at the run's first pose checkpoint if that comes first)
STARTUP_KILLS = 0.1
STARTUP_S = 1.5
RUN_TIMEOUT_S = 240.0
#: a run whose first kill came after its missions had ended is run again, with a new draw
MAX_DRAWS = 5
#: the simulated robot ends this close to the last mission's source
HOME_TOLERANCE_M = 0.25


def write_config(folder: Path, sim_seed: int, policy: str) -> Path:
    lines = [f"extends = {json.dumps(str(REPO / 'config.toml'))}", "[runtime]",
             f"state_dir = {json.dumps(str(folder / 'state'))}",
             f'on_restart = "{policy}"', "[simulation]", f"seed = {sim_seed}"]
    for source, destination, wait in MISSIONS:
        lines += ["[[missions]]", f'source = "{source}"', f'destination = "{destination}"',
                  f"wait_s = {wait}"]
    path = folder / "c.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _last_run_id(journal: Path) -> int:
    if not journal.exists():
        return 0
    with JournalReader(journal) as reader:
        run = reader.last_run()
    return 0 if run is None else run.id


#: started instead of `python -m alpha_n_daemon` for an "exact" kill: the daemon SIGKILLs
#: itself as its virtual clock passes the moment (argv[1]), so the kill lands on the same
#: simulated instant on any machine (what the journal's writer thread had committed by
#: then still depends on the machine)
EXACT_KILLER = """
import os, signal, sys
from alpha_n_daemon.runtime import virtual_time
moment = float(sys.argv.pop(1))
advance = virtual_time.VirtualTimeLoop.advance
def advance_then_die(self, seconds):
    advance(self, seconds)
    if self.time() >= moment:
        os.kill(os.getpid(), signal.SIGKILL)
virtual_time.VirtualTimeLoop.advance = advance_then_die
from alpha_n_daemon.cli import main
sys.exit(main(sys.argv[1:]))
"""


@dataclass
class Kill:
    #: "start-up": a wall-clock instant after the start; "virtual": from outside, once the
    #: pose checkpoint shows the run's virtual clock past `at` (lands a little later, by
    #: the machine's speed); "exact": by the daemon itself at `at` (deterministic)
    planned: str
    at: float  # wall seconds after the start, or virtual seconds of the run
    killed: bool = False
    phase: str | None = None  # the machine's phase at the last checkpoint
    mission: str | None = None
    virtual_t: float | None = None
    journal_ok: bool | None = None
    report_ok: bool | None = None
    exit_code: int | None = None  # the start's, when it ended before its kill


def _daemon(cfg: Path, log: Path, report: Path | None = None,
            die_at: float | None = None) -> subprocess.Popen[bytes]:
    start = ["-m", "alpha_n_daemon"] if die_at is None else ["-c", EXACT_KILLER, str(die_at)]
    args = [sys.executable, *start, "run", "--config", str(cfg), "--log-format", "json"]
    if report is not None:
        args += ["--report", str(report)]
    with log.open("ab") as out:
        return subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=REPO)


def run_and_kill(cfg: Path, state: Path, kill: Kill, log: Path,
                 report: Path | None = None) -> Kill:
    """One start, SIGKILLed at `kill`'s moment (if it has not ended by then: it then
    wrote `report`, when given)."""
    run_id = _last_run_id(state / JOURNAL_FILE) + 1
    checkpoint = state / CHECKPOINT_FILE
    began = time.monotonic()
    proc = _daemon(cfg, log, report, kill.at if kill.planned == "exact" else None)
    try:
        while proc.poll() is None:
            if time.monotonic() - began > RUN_TIMEOUT_S:
                raise RuntimeError(f"{cfg}: the daemon did not end in {RUN_TIMEOUT_S:g} s")
            if kill.planned == "exact":
                due = False
            elif kill.planned == "start-up":  # ... or once the run has begun moving (a
                # fast machine starts up in less than STARTUP_S: the kill would land in
                # the middle of a mission, at a moment that depends on the machine)
                doc = SlotFile.read(checkpoint)
                due = time.monotonic() - began >= kill.at or (
                    doc is not None and doc.get("run") == run_id)
            else:
                doc = SlotFile.read(checkpoint)
                due = doc is not None and doc.get("run") == run_id and doc["t"] >= kill.at
            if due:
                proc.send_signal(signal.SIGKILL)
                proc.wait(30)
                kill.killed = proc.returncode == -signal.SIGKILL
                break
            time.sleep(0.002)
        if kill.planned == "exact":
            kill.killed = proc.returncode == -signal.SIGKILL
        if not kill.killed:
            kill.exit_code = proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    doc = SlotFile.read(checkpoint)
    if kill.killed and doc is not None and doc.get("run") == run_id:
        kill.phase, kill.mission, kill.virtual_t = doc.get("phase"), doc.get("mission"), \
            round(float(doc["t"]), 2)
    return kill


def journal_opens(path: Path) -> bool:
    """The journal a kill left: it opens, passes SQLite's integrity check and reads."""
    if not path.exists():
        return True  # killed before it was created: nothing to damage
    try:
        with JournalReader(path) as reader:
            (verdict,) = reader._conn.execute("PRAGMA integrity_check").fetchone()
            for run in reader.runs():
                for mission in reader.missions(run.id):
                    reader.transitions(mission.id)
    except (sqlite3.Error, Exception):  # noqa: BLE001 - any failure is the verdict
        return False
    return verdict == "ok"


def report_json(state: Path) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "alpha_n_daemon", "report", "--json",
                           "--state-dir", str(state)], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    return proc.returncode, proc.stdout


@dataclass
class Chain:
    """One mission of the first run's queue and the missions that carried it on."""

    first: str
    ids: list[str]
    final_state: str
    delivered: int
    completed: int
    failure: str | None


def chains(state: Path) -> tuple[list[Chain], int, list[str]]:
    """The first run's missions followed to their last successor; how many missions the
    config queued in later runs (fresh starts: there should be none); problems."""
    problems: list[str] = []
    with JournalReader(state / JOURNAL_FILE) as reader:
        runs = reader.runs()
        rows = {m.id: m for run in runs for m in reader.missions(run.id)}
        steps = {m: reader.transitions(m) for m in rows}
    successor: dict[str, str] = {}
    has_parent: set[str] = set()
    for mission_id, transitions in steps.items():
        queued = transitions[0].fields if transitions and transitions[0].name == "queued" \
            else {}
        parent = queued.get("resumes") or queued.get("requeued_from")
        if parent is not None:
            if parent in successor:
                problems.append(f"{parent} carried on twice ({successor[parent]}, "
                                f"{mission_id})")
            successor[parent] = mission_id
            has_parent.add(mission_id)
    first_run = runs[0].id
    out = []
    for mission in reader_order(rows, first_run):
        ids = [mission.id]
        while ids[-1] in successor:
            ids.append(successor[ids[-1]])
        last = rows[ids[-1]]
        delivered = sum(1 for m in ids for t in steps[m]
                        if t.kind == "event" and t.name == "delivered")
        completed = sum(1 for m in ids if rows[m].state == "completed")
        report = last.report or {}
        failure = report.get("failure")
        if failure is None and steps[last.id]:
            failure = steps[last.id][-1].fields.get("reason")
        out.append(Chain(mission.id, ids, last.state, delivered, completed, failure))
    fresh = sum(1 for m in rows.values() if m.run_id != first_run and m.id not in has_parent)
    return out, fresh, problems


def reader_order(rows: dict[str, Any], run_id: int) -> list[Any]:
    return sorted((m for m in rows.values() if m.run_id == run_id), key=lambda m: m.position)


def at_home(state: Path) -> float | None:
    """How far the simulated robot stands from A (the last mission's source)."""
    doc = SlotFile.read(state / SIM_WORLD_FILE)
    return None if doc is None else math.hypot(doc["x"], doc["y"])


@dataclass
class RunResult:
    index: int
    sim_seed: int
    kills: list[Kill] = field(default_factory=list)
    final_exit: int | None = None
    missions: int = 0
    completed: int = 0
    outcomes: dict[str, int] = field(default_factory=dict)
    duplicates: int = 0
    lost: int = 0
    report_matches: bool = False
    home_m: float | None = None
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: first kills drawn past the missions' end (the run ended first): drawn again
    redraws: int = 0


def crash_run(index: int, seed: int, kills: int, policy: str, base: Path,
              lose_checkpoint: bool = False, exact: bool = False) -> RunResult:
    rng = random.Random(seed * 100_003 + index)
    result = RunResult(index, 100 + index)
    began = time.monotonic()
    for attempt in range(MAX_DRAWS):  # a moment drawn past the missions' end: draw again
        folder = base / f"run-{index:03d}" / f"draw-{attempt}"
        folder.mkdir(parents=True)
        cfg = write_config(folder, result.sim_seed, policy)
        state = folder / "state"
        log = folder / "daemon.log"
        report = folder / "report.json"
        result.kills = []
        for _ in range(kills):
            kill = (Kill("start-up", round(rng.uniform(0.0, STARTUP_S), 3))
                    if rng.random() < STARTUP_KILLS
                    else Kill("exact" if exact else "virtual",
                              round(rng.uniform(0.0, VIRTUAL_S), 2)))
            run_and_kill(cfg, state, kill, log, report)
            if kill.killed and lose_checkpoint:  # a power cut that lost it: the journal only
                (state / CHECKPOINT_FILE).unlink(missing_ok=True)
            if kill.killed:
                kill.journal_ok = journal_opens(state / JOURNAL_FILE)
                if (state / JOURNAL_FILE).exists():
                    code, out = report_json(state)
                    kill.report_ok = code == 0 and "missions" in json.loads(out or "{}")
            result.kills.append(kill)
            if not kill.killed:
                break  # it ended first, and finished the work: a later start is a fresh one
        if result.kills[0].killed:
            break
        result.redraws += 1
    if result.kills and not result.kills[-1].killed:
        result.final_exit = result.kills[-1].exit_code
    elif result.kills:  # the start that finishes the work
        proc = _daemon(cfg, log, report)
        try:
            result.final_exit = proc.wait(RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
            result.problems.append("the last start did not end in time")
    found, fresh, problems = chains(state)
    result.problems += problems
    if fresh:
        result.problems.append(f"{fresh} mission(s) queued again by a later fresh start")
        result.duplicates += fresh
    result.missions = len(found)
    if len(found) != len(MISSIONS):
        result.problems.append(f"the first run queued {len(found)} missions, not "
                               f"{len(MISSIONS)}")
    for chain in found:
        outcome = chain.final_state
        if outcome in ("queued", "running", "interrupted") and not (
                policy == "abandon" and outcome == "interrupted"):
            result.lost += 1
            result.problems.append(f"mission {chain.first} lost: it ends {outcome} "
                                   f"({' -> '.join(chain.ids)})")
        if chain.delivered > 1 or chain.completed > 1:
            result.duplicates += 1
            result.problems.append(f"mission {chain.first} delivered {chain.delivered} "
                                   f"times, completed {chain.completed} times")
        key = outcome if outcome != "failed" else f"failed: {chain.failure}"
        result.outcomes[key] = result.outcomes.get(key, 0) + 1
        if outcome == "completed" and chain.delivered == 1:
            result.completed += 1
        elif policy == "resume":
            result.problems.append(f"mission {chain.first} ends {outcome}: {chain.failure}")
    if report.exists():
        code, out = report_json(state)
        result.report_matches = code == 0 and out == report.read_text()
        if not result.report_matches:
            result.problems.append("`alpha-n report --json` differs from the --report file")
    elif result.final_exit is None and not any(k.killed for k in result.kills):
        result.report_matches = True  # never killed: nothing to compare
    if policy == "resume":
        result.home_m = at_home(state)
        if result.home_m is None or result.home_m > HOME_TOLERANCE_M:
            result.problems.append(f"the simulated robot ends {result.home_m} m from A")
    for kill in result.kills:
        if kill.killed and not kill.journal_ok:
            result.problems.append(f"the journal a kill left does not open ({kill})")
        if kill.killed and kill.report_ok is False:
            result.problems.append(f"`alpha-n report --json` failed after a kill ({kill})")
    result.seconds = round(time.monotonic() - began, 2)
    return result


def describe(r: RunResult) -> str:
    kills = ", ".join(
        (f"t={k.virtual_t:g} s {k.phase}" if k.planned in ("virtual", "exact") else
         f"start-up +{k.at:g} s") if k.killed else "ended before its kill" for k in r.kills)
    verdict = "ok" if not r.problems else "PROBLEMS: " + "; ".join(r.problems)
    return (f"run {r.index:3d} (sim seed {r.sim_seed}): killed at {kills}; "
            f"{r.completed}/{r.missions} completed, exit {r.final_exit}, "
            f"{r.seconds:.1f} s: {verdict}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kills", type=int, default=1, help="kills per run (each restarted)")
    parser.add_argument("--policy", default="resume",
                        choices=["resume", "return_to_source", "abandon"])
    parser.add_argument("--workers", type=int, default=1, help="runs at a time")
    parser.add_argument("--lose-checkpoint", action="store_true",
                        help="remove the pose checkpoint after each kill (as a power cut "
                             "may): the restart has only the journal's last verification")
    parser.add_argument("--exact", action="store_true",
                        help="the daemon kills itself at the virtual moment drawn (the same "
                             "instant on any machine) instead of being killed from outside")
    parser.add_argument("--json", type=Path, help="write the figures and every run here")
    parser.add_argument("--keep", type=Path, help="keep the runs' folders here")
    args = parser.parse_args(argv)
    base = args.keep or Path(tempfile.mkdtemp(prefix="alpha-n-crash-"))
    base.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    results: list[RunResult] = []
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        futures = [pool.submit(crash_run, i, args.seed, args.kills, args.policy, base,
                               args.lose_checkpoint, args.exact) for i in range(args.runs)]
        for future in futures:
            results.append(future.result())
            print(describe(results[-1]), flush=True)
    elapsed = time.monotonic() - began
    kills = [k for r in results for k in r.kills]
    phases: dict[str, int] = {}
    for k in kills:
        if k.killed:
            key = k.phase or ("start-up" if k.planned == "start-up" else "before a mission")
            phases[key] = phases.get(key, 0) + 1
    outcomes: dict[str, int] = {}
    for r in results:
        for key, n in r.outcomes.items():
            outcomes[key] = outcomes.get(key, 0) + n
    figures = {
        "runs": len(results), "policy": args.policy, "kills_per_run": args.kills,
        "checkpoint_lost": args.lose_checkpoint, "exact_kills": args.exact,
        "kills": sum(k.killed for k in kills),
        "ended_before_their_kill": sum(not k.killed for k in kills),
        "redrawn_after_ending_first": sum(r.redraws for r in results),
        "killed_while": dict(sorted(phases.items(), key=lambda p: -p[1])),
        "journal_opens_after_kill": sum(bool(k.journal_ok) for k in kills if k.killed),
        "missions": sum(r.missions for r in results),
        "missions_completed": sum(r.completed for r in results),
        "outcomes": outcomes,
        "duplicates": sum(r.duplicates for r in results),
        "lost": sum(r.lost for r in results),
        "report_matches": sum(r.report_matches for r in results),
        "runs_with_problems": sum(bool(r.problems) for r in results),
        "seconds": round(elapsed, 1),
        "seconds_per_run": round(sum(r.seconds for r in results) / max(1, len(results)), 2),
    }
    print(json.dumps(figures, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps({"figures": figures,
                                         "runs": [asdict(r) for r in results]}, indent=1))
    if args.keep is None:
        import shutil

        shutil.rmtree(base, ignore_errors=True)
    return 0 if figures["runs_with_problems"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
