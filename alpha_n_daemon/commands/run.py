"""`alpha-n run`: the daemon. Performs the configured missions (in simulation by default)."""

from __future__ import annotations

import argparse
import asyncio

from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit
from alpha_n_daemon.runtime.devices import DeviceSetupError
from alpha_n_daemon.runtime.logging import configure_logging
from alpha_n_daemon.runtime.supervisor import Daemon
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop
from alpha_n_daemon.tasks.executor import MissionContext


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("run", help="run the daemon: perform the configured missions")
    add_config_argument(parser, required=False)
    parser.add_argument("--report", metavar="FILE", help="write the mission report (JSON)")
    parser.add_argument("--log-format", choices=["console", "json"], default=None,
                        help="default: console on a terminal, JSON lines otherwise")
    parser.add_argument("--log-level", default="info",
                        choices=["debug", "info", "warning", "error"])
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config_or_exit(args.config)
    context = MissionContext()
    configure_logging(args.log_format, context, args.log_level)
    virtual = cfg.runtime.backend == "sim" and cfg.simulation.time == "virtual"
    daemon = Daemon(cfg, args.report, context)
    try:
        with asyncio.Runner(loop_factory=VirtualTimeLoop if virtual else None) as runner:
            return runner.run(daemon.run())
    except DeviceSetupError as exc:
        raise CommandError(str(exc)) from None
