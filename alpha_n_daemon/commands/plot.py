"""`alpha-n plot-map` and `alpha-n plot-run`: the floor, and a mission drawn on it, as PNGs.

plot-map loads and validates the config exactly as every command does (a bad one exits 2
with each problem as `section.key: what is wrong`). plot-run reads a report that `alpha-n
run --report` wrote; the report carries its map (up to MAX_EMBEDDED_MAP_ENTRIES entries),
so `--config` is needed only for a larger one, or to draw on another map. Every problem
with the files (missing, unreadable, not a report, an output that cannot be written) is
one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit
from alpha_n_daemon.config import gc_paused
from alpha_n_daemon.mission_report import ReportPathError, check_report_path
from alpha_n_daemon.planning import FloorMap


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("plot-map", help="draw the config's floor map as a PNG",
                            description="Draw the floor: corridors (to scale), lengths and "
                            "costs, one-way arrows, rooms and junctions, node and corridor "
                            "tags.")
    add_config_argument(parser)
    parser.add_argument("-o", "--output", required=True, metavar="OUT.png",
                        help="the PNG to write")
    parser.set_defaults(handler=run_map)

    parser = sub.add_parser("plot-run", help="draw a mission report on its map as a PNG",
                            description="Draw a mission from its report: planned and return "
                            "routes, the estimated (and in simulation the true) trajectory, "
                            "tags read and missed, relocation scans, obstacles and the "
                            "closest approach.")
    parser.add_argument("report", metavar="REPORT", help="the JSON report of `alpha-n run`")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.png",
                        help="the PNG to write")
    parser.add_argument("--config", "-c", metavar="FILE", default=None,
                        help="the config whose map to draw on (default: the map the report "
                             "carries)")
    parser.add_argument("--mission", type=int, default=1, metavar="N",
                        help="which mission of the report (default: the first)")
    parser.set_defaults(handler=run_run)


def _check_output(path: str) -> Path:
    try:  # before any drawing: a picture that cannot be written is not drawn
        return check_report_path(path, option="-o")
    except ReportPathError as exc:
        raise CommandError(str(exc)) from None


def run_map(args: argparse.Namespace) -> int:
    out = _check_output(args.output)
    cfg = load_config_or_exit(args.config)
    from alpha_n_daemon.plots.common import PlotOutputError
    from alpha_n_daemon.plots.map_plot import map_title, plot_map

    with gc_paused():
        floor_map = FloorMap.from_config(cfg.map)
    try:
        plot_map(floor_map, out, map_title(floor_map, args.config))
    except PlotOutputError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {out}")
    return 0


def run_run(args: argparse.Namespace) -> int:
    out = _check_output(args.output)
    from alpha_n_daemon.plots.common import PlotOutputError
    from alpha_n_daemon.plots.run_plot import ReportError, load_run, plot_run, read_report

    try:
        doc = read_report(args.report)
        if args.config is not None:
            cfg = load_config_or_exit(args.config)
            with gc_paused():
                floor_map = FloorMap.from_config(cfg.map)
            run = load_run(doc, args.mission, floor_map, source=args.report)
        else:
            run = load_run(doc, args.mission, None, source=args.report)
    except ReportError as exc:
        raise CommandError(str(exc)) from None
    try:
        plot_run(run, out)
    except PlotOutputError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {out}")
    return 0
