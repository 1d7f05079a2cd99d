"""Mission journal benchmark: how fast the journal commits, and what that costs the speed loop.

1. Writes per second: transitions handed to a journal (runtime/journal.py: WAL,
   synchronous=FULL) and committed by its writer thread, (a) as fast as they can be handed
   over (the writer batches whatever queued up into one transaction: one sync per batch),
   and (b) one at a time, each waited for before the next (one sync per transition: the
   worst case, a daemon that records one transition now and then).
2. The speed loop's period error (alpha_n_daemon.bench.loop_bench: the 50 Hz loop on the
   simulated motors in a real-time event loop) with no journal; while a thread keeps the
   journal's queue full so that its writer commits at its highest rate the whole time (the
   way loop_bench runs the detector beside it), with records serialized beforehand (the
   writer alone) and through `Journal.event`; while the loop itself records 100
   transitions/s; and with no journal again (the run's noise): p50, p99 and max of
   |start - due| and their ratios against the first phase. Also what one `Journal.event`
   call costs the loop (the only journal work the loop does).

    .venv/bin/python scripts/bench_journal.py [--seconds 5] [--dir DIR]

`--dir`: where the journal is written (default: a temporary directory; it should be on the
disk the robot's state directory is on: tmpfs makes every sync free).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from alpha_n_daemon.bench.loop_bench import speed_loop_phase  # noqa: E402
from alpha_n_daemon.config import MissionConfig, load_config  # noqa: E402
from alpha_n_daemon.runtime.journal import JOURNAL_FILE, MAX_BATCH, Journal  # noqa: E402
from alpha_n_daemon.runtime.logging import MissionContext, configure_logging  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MISSION = MissionConfig(source="A", destination="F")
#: a typical event's fields (node_verified, with a correction)
FIELDS = {"node": "D", "recalibrated": True, "correction_m": 0.006}


class Commits:
    """Counts the writer's commits (its on_commit callback) and wakes a waiter on each."""

    def __init__(self) -> None:
        self.count = 0
        self.records = 0
        self.event = threading.Event()

    def __call__(self, committed: int) -> None:
        self.count += 1
        self.records = committed
        self.event.set()


def _journal(folder: Path, commits: Commits) -> Journal:
    journal = Journal.open(folder / JOURNAL_FILE, on_commit=commits)
    journal.mission_queued("1-bench", 0, MISSION)
    journal.mission_started("1-bench", 0.0)
    return journal


def batched_rate(folder: Path, count: int) -> dict[str, float]:
    commits = Commits()
    journal = _journal(folder, commits)
    t0 = time.perf_counter()
    for i in range(count):
        journal.event("1-bench", "node_verified", "info", FIELDS, float(i))
    handed = time.perf_counter() - t0
    assert journal.close(120.0), "the journal lost records"
    elapsed = time.perf_counter() - t0
    return {"transitions": count, "seconds": elapsed, "per_s": count / elapsed,
            "commits": commits.count, "per_commit": journal.committed / max(1, commits.count),
            "event_call_us": 1e6 * handed / count}


def one_at_a_time_rate(folder: Path, count: int) -> dict[str, float]:
    commits = Commits()
    journal = _journal(folder, commits)
    while commits.records < 4:  # the set-up records
        commits.event.wait(5.0)
        commits.event.clear()
    t0 = time.perf_counter()
    for i in range(count):
        want = commits.records + 1
        journal.event("1-bench", "node_verified", "info", FIELDS, float(i))
        while commits.records < want:
            commits.event.wait(5.0)
            commits.event.clear()
    elapsed = time.perf_counter() - t0
    assert journal.close(30.0)
    return {"transitions": count, "seconds": elapsed, "per_s": count / elapsed,
            "commit_ms": 1e3 * elapsed / count}


def loop_phase(cfg: Any, seconds: float, journal: Journal | None = None,
               feed: str = "none") -> dict[str, Any]:
    """The speed loop for `seconds`, beside the journal fed one way:
    "none": no journal; "writer": a thread keeps the queue full of records serialized
    beforehand (the writer thread alone, at its highest rate); "api": a thread keeps it full
    through `Journal.event` (serializing each one too); "loop": a task on the loop itself
    records 100 transitions/s (the executor steps at 20 Hz: a busy mission's rate, and
    more)."""
    stop = threading.Event()
    fields_json = json.dumps(FIELDS, separators=(",", ":"))

    def fill() -> None:
        assert journal is not None
        i = 0
        while not stop.is_set():
            if journal.pending >= 2 * MAX_BATCH:
                time.sleep(0.0005)
                continue
            for _ in range(200):
                i += 1
                if feed == "writer":  # (the journal's own queue, as its methods fill it)
                    journal._put("transition", "1-bench", journal._next_seq("1-bench"),
                                 float(i), time.time(), "event", "node_verified", "info",
                                 fields_json)
                else:
                    journal.event("1-bench", "node_verified", "info", FIELDS, float(i))

    async def run() -> dict[str, float]:
        async def every_10_ms() -> None:
            assert journal is not None
            loop = asyncio.get_running_loop()
            while True:
                journal.event("1-bench", "node_verified", "info", FIELDS, loop.time())
                await asyncio.sleep(0.01)

        task = asyncio.create_task(every_10_ms()) if feed == "loop" else None
        try:
            return await speed_loop_phase(cfg, seconds)
        finally:
            if task is not None:
                task.cancel()

    filler = threading.Thread(target=fill, daemon=True) if feed in ("writer", "api") else None
    before = journal.committed if journal is not None else 0
    t0 = time.perf_counter()
    if filler is not None:
        filler.start()
    try:
        stats = asyncio.run(run())
    finally:
        stop.set()
        if filler is not None:
            filler.join()
    elapsed = time.perf_counter() - t0
    out: dict[str, Any] = {"stats": stats, "committed_per_s": 0.0}
    if journal is not None:
        out["committed_per_s"] = (journal.committed - before) / elapsed
    return out


def _ratio(a: float, b: float) -> str:
    return f"{a / b:8.2f}" if b > 0 else f"{'-':>8}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per speed-loop phase")
    parser.add_argument("--transitions", type=int, default=100_000,
                        help="for the batched write rate")
    parser.add_argument("--single", type=int, default=500,
                        help="for the one-at-a-time write rate")
    parser.add_argument("--dir", default=None, help="where to write the journal")
    parser.add_argument("--config", default=str(REPO / "config.toml"))
    args = parser.parse_args()
    configure_logging("console", MissionContext(), "warning", stream=sys.stderr)
    cfg = load_config(args.config)
    root = Path(tempfile.mkdtemp(prefix="bench-journal-", dir=args.dir))
    try:
        batched = batched_rate(root / "a", args.transitions)
        single = one_at_a_time_rate(root / "b", args.single)
        phases: dict[str, dict[str, Any]] = {"no journal": loop_phase(cfg, args.seconds)}
        for i, feed in enumerate(("writer", "api", "loop")):
            journal = _journal(root / f"c{i}", Commits())
            phases[feed] = loop_phase(cfg, args.seconds, journal, feed)
            assert journal.close(120.0), "the journal lost records"
        phases["no journal again"] = loop_phase(cfg, args.seconds)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    print(f"journal on {root.parent} (WAL, synchronous=FULL)")
    print(f"  batched:      {batched['per_s']:10,.0f} transitions/s committed "
          f"({batched['transitions']:,} in {batched['seconds']:.2f} s, {batched['commits']:,} "
          f"commits, {batched['per_commit']:.0f} records per commit)")
    print(f"  one at a time:{single['per_s']:10,.0f} transitions/s "
          f"({single['commit_ms']:.2f} ms per commit: each one synced before the next)")
    print(f"  Journal.event on the loop: {batched['event_call_us']:.1f} us per call")
    rate = cfg.motors.speed_loop.rate_hz
    print(f"speed loop period error at {rate:g} Hz (|start - due| per period, ms), "
          f"{args.seconds:g} s per phase, in this order; ratios against the first phase")
    print("  writer: the journal's writer at its highest rate (a thread keeps its queue full "
          "of records serialized beforehand)")
    print("  api:    the same through Journal.event (the thread serializes each record too)")
    print("  loop:   100 transitions/s recorded by a task on the loop (a busy mission: 20 Hz "
          "steps)")
    base = phases["no journal"]["stats"]
    print(f"  {'':18}{'periods':>8}{'p50_ms':>9}{'p99_ms':>9}{'max_ms':>9}{'overruns':>9}"
          f"{'p50/base':>9}{'p99/base':>9}{'max/base':>9}{'commits/s':>11}")
    for name, phase in phases.items():
        st = phase["stats"]
        print(f"  {name:18}{st['n']:8d}{st['p50_ms']:9.3f}{st['p99_ms']:9.3f}"
              f"{st['max_ms']:9.3f}{st.get('overruns', 0):9d}"
              + "".join(f"{_ratio(st[k], base[k]):>9}" for k in ("p50_ms", "p99_ms", "max_ms"))
              + f"{phase['committed_per_s']:11,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
