"""`alpha-n bench TARGET`: the project's benchmarks (figures are ratios to a baseline)."""

from __future__ import annotations

import argparse
import json

from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run a benchmark")
    targets = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    planner = targets.add_parser("planner", help="Dijkstra vs scipy on a building-sized map")
    planner.add_argument("--nodes", type=int, default=100_000)
    planner.add_argument("--missing", type=float, default=0.1, help="fraction of corridors removed")
    planner.add_argument("--sources", type=int, default=7)
    planner.add_argument("--seed", type=int, default=1)
    planner.add_argument("--json", action="store_true")
    planner.set_defaults(handler=_planner)

    loop = targets.add_parser("loop", help="speed-loop period error, idle vs busy detector")
    add_config_argument(loop, required=False)
    loop.add_argument("--seconds", type=float, default=20.0,
                      help="per phase (200 s = 10,000 periods at 50 Hz)")
    loop.add_argument("--json", action="store_true")
    loop.set_defaults(handler=_loop)


def _planner(args: argparse.Namespace) -> int:
    try:
        import scipy  # noqa: F401

        from alpha_n_daemon.bench.planner_bench import format_result, run_planner_bench
    except ImportError:
        raise CommandError("the planner benchmark needs scipy: pip install -e '.[dev]'") from None
    result = run_planner_bench(args.nodes, args.missing, args.sources, args.seed)
    if args.json:
        print(json.dumps({**result.__dict__, "ratio": result.ratio}))
    else:
        print(format_result(result))
    return 0 if result.costs_agree else 1


def _loop(args: argparse.Namespace) -> int:
    from alpha_n_daemon.bench.loop_bench import format_loop_result, run_loop_bench

    cfg = load_config_or_exit(args.config)
    if cfg.runtime.backend != "sim":
        raise CommandError("the loop benchmark runs on the simulated motors: backend = \"sim\"")
    result = run_loop_bench(cfg, args.seconds)
    if args.json:
        print(json.dumps(result.__dict__))
    else:
        print(format_loop_result(result, cfg.motors.speed_loop.rate_hz))
    return 0
