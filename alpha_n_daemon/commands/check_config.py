"""`alpha-n check-config FILE`: validate a config, print a one-line summary."""

from __future__ import annotations

import argparse

from alpha_n_daemon.commands import load_config_or_exit


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("check-config", help="validate a config file")
    parser.add_argument("file", metavar="FILE")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config_or_exit(args.file)
    corridors = len({frozenset((e.from_, e.to)) for e in cfg.map.edges})
    missions = ", ".join(f"{m.source}->{m.destination}" for m in cfg.missions) or "none"
    print(
        f"{args.file}: OK: {len(cfg.map.nodes)} nodes, {corridors} corridors "
        f"(cell {cfg.map.cell_size_m:g} m); missions: {missions}; "
        f"backend {cfg.runtime.backend}"
    )
    return 0
