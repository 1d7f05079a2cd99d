"""`alpha-n report`: the last run's missions (or one mission), rebuilt from the journal.

Human-readable by default; `--json` prints the document `alpha-n run --report` writes, the
same structure and text (`alpha-n plot-run` draws it). The journal is the one the daemon
keeps: `--state-dir DIR`, else `[runtime] state_dir` of `--config FILE`, else the default
(`runtime.journal.default_state_dir`). A missing, damaged or newer journal, or a mission it
does not hold, is one line on stderr and exit 2. The daemon may be running meanwhile:
the report is of its last commit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from alpha_n_daemon.commands import CommandError, load_config_or_exit
from alpha_n_daemon.journal_report import (
    JournalReader,
    RunView,
    format_run,
    report_text,
    run_view,
)
from alpha_n_daemon.runtime.journal import JournalError, journal_path


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("report", help="print the missions of the last run from the "
                            "mission journal",
                            description="The last run's missions (or one mission) rebuilt "
                            "from the mission journal: human-readable, or with --json the "
                            "report `alpha-n run --report` writes.")
    parser.add_argument("--mission", metavar="ID", default=None,
                        help="one mission: its id (any run), or N for the N-th mission of "
                             "the last run; shows its transitions too")
    parser.add_argument("--json", action="store_true",
                        help="the report's JSON (as `alpha-n run --report` writes it)")
    parser.add_argument("--state-dir", metavar="DIR", default=None,
                        help="the journal's directory (default: the config's [runtime] "
                             "state_dir, else the daemon's default)")
    parser.add_argument("--config", "-c", metavar="FILE", default=None,
                        help="the daemon's config: where its journal is")
    parser.set_defaults(handler=run)


def _path(args: argparse.Namespace) -> Path:
    if args.state_dir is not None:
        if not args.state_dir.strip():
            raise CommandError("--state-dir: the path is empty")
        return journal_path(args.state_dir)
    if args.config is not None:
        runtime = load_config_or_exit(args.config).runtime
        return journal_path(runtime.state_dir, runtime.backend)
    return journal_path(None)


def run(args: argparse.Namespace) -> int:
    path = _path(args)
    try:
        with JournalReader(path) as reader:
            view = _view(reader, args.mission)
    except JournalError as exc:
        raise CommandError(str(exc)) from None
    if args.json:
        sys.stdout.write(report_text(view.doc()))
    else:
        sys.stdout.write(format_run(view, path, timeline=args.mission is not None))
    return 0


def _view(reader: JournalReader, wanted: str | None) -> RunView:
    if wanted is None:
        run = reader.last_run()
        if run is None:
            raise JournalError(f"journal {reader.path}: no run recorded yet")
        return run_view(reader, run)
    mission = reader.mission(wanted)
    if mission is None and wanted.isdigit():
        run = reader.last_run()
        missions = reader.missions(run.id) if run is not None else []
        index = int(wanted) - 1
        if 0 <= index < len(missions):
            mission = missions[index]
    if mission is None:
        raise JournalError(f"journal {reader.path}: no mission {wanted!r}")
    run = reader.run(mission.run_id)
    assert run is not None  # (a mission's run is in the journal: the foreign key)
    return run_view(reader, run, only=mission.id)
