"""`alpha-n run`: the daemon. Performs the configured missions (in simulation by default).

Before anything moves: the config, the report's path and the detector's weights are
checked, then the mission journal is opened (`[runtime] journal`, in `state_dir`): a journal
that is damaged, from a newer alpha-n or in use by another daemon is a one-line error, exit
2. Then the control API's socket is bound (`[runtime] control_api`, `control_socket`;
api/listener.py): one that is in use, not a socket, or in a directory that cannot be
written is a one-line error, exit 2. The daemon closes both on its way out.
"""

from __future__ import annotations

import argparse
import asyncio
import os

from alpha_n_daemon.api.listener import ControlSocket, ControlSocketError
from alpha_n_daemon.commands import CommandError, add_config_argument, load_config_or_exit
from alpha_n_daemon.commands.check_config import detector_load_problems
from alpha_n_daemon.mission_report import ReportPathError, check_report_path
from alpha_n_daemon.runtime.devices import DeviceSetupError
from alpha_n_daemon.runtime.journal import JournalError
from alpha_n_daemon.runtime.logging import MissionContext, configure_logging
from alpha_n_daemon.runtime.resume import open_for_restart
from alpha_n_daemon.runtime.supervisor import Daemon, StopSignals
from alpha_n_daemon.runtime.virtual_time import VirtualTimeLoop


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
    # First: SIGTERM/SIGINT are recorded from now until the process exits (never a
    # KeyboardInterrupt traceback, never death by signal); one that arrives during start-up
    # stops the daemon before any driver is built. At the end they are ignored: a stop that
    # was asked for twice still exits with the status the log gives.
    signals = StopSignals()
    signals.install()
    try:
        return _run(args, signals)
    finally:
        signals.ignore()


def _run(args: argparse.Namespace, signals: StopSignals) -> int:
    cfg = load_config_or_exit(args.config)
    if args.report is not None:
        try:  # before anything moves: no mission for a report that cannot be written
            check_report_path(args.report)
        except ReportPathError as exc:
            raise CommandError(str(exc)) from None
    # Before anything moves too: weights the detector model cannot load (the devices load
    # them again; for the shipped model that costs a fraction of a second).
    problems = detector_load_problems(cfg)
    if problems:
        raise CommandError(f"{args.config}: {problems[0]}")
    context = MissionContext()
    configure_logging(args.log_format, context, args.log_level)
    virtual = cfg.runtime.backend == "sim" and cfg.simulation.time == "virtual"
    journal = None
    if cfg.runtime.journal_file is not None:
        try:
            journal = open_for_restart(cfg, cfg.runtime.journal_file,
                                       os.path.abspath(args.config))
        except JournalError as exc:
            raise CommandError(str(exc)) from None
    control = None
    try:
        socket_path = cfg.runtime.control_socket_path
        if socket_path is not None:
            try:
                control = ControlSocket.bind(socket_path)
            except ControlSocketError as exc:
                raise CommandError(str(exc)) from None
        daemon = Daemon(cfg, args.report, context, signals=signals, journal=journal,
                        control=control)
        with asyncio.Runner(loop_factory=VirtualTimeLoop if virtual else None) as runner:
            return runner.run(daemon.run())
    except DeviceSetupError as exc:
        raise CommandError(str(exc)) from None
    finally:
        if control is not None:
            control.close()  # (done already if it ran)
        if journal is not None:
            journal.close(cfg.runtime.shutdown_stage_timeout_s)  # (done already if it ran)
