"""`alpha-n run`: the daemon (placeholder until the runtime lands)."""

from __future__ import annotations

import argparse

from alpha_n_daemon.commands import add_config_argument, load_config_or_exit


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("run", help="run the daemon: perform the configured missions")
    add_config_argument(parser, required=False)
    parser.add_argument("--report", metavar="FILE", help="write the mission report (JSON)")
    parser.add_argument("--log-format", choices=["console", "json"], default=None)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    load_config_or_exit(args.config)
    raise NotImplementedError
