"""The `alpha-n` command line: parses arguments and dispatches to alpha_n_daemon.commands.

Ctrl-C: `main` is the console script's entry point, and everything heavy (numpy, numba,
torch, cv2 behind the command modules) is imported inside it, not when this module is
imported: a SIGINT while they load (the first second or so) is a KeyboardInterrupt that
`main` turns into one line on stderr and exit 0, the status of a stop that was asked for
(exit_codes.OK). Once `alpha-n run` installs its StopSignals a SIGINT is no longer an
exception at all (runtime/supervisor.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from alpha_n_daemon import __version__, exit_codes

#: what an interrupted command prints on stderr (no traceback)
INTERRUPTED = "alpha-n: interrupted"


def build_parser() -> argparse.ArgumentParser:
    # Imported here, inside main's try, for the reason in the module docstring.
    from alpha_n_daemon.commands import (
        bench,
        check_config,
        control,
        detector,
        experiment,
        motors,
        plan,
        plot,
        report,
        run,
        tag,
    )

    parser = argparse.ArgumentParser(
        prog="alpha-n", description="Alpha-N delivery robot daemon and tools"
    )
    parser.add_argument("--version", action="version", version=f"alpha-n {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (run, report, check_config, plan, plot, motors, tag, detector, bench, experiment,
                   control):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return exit_codes.OK


def _main(argv: Sequence[str] | None) -> int:
    from alpha_n_daemon.commands import CommandError
    from alpha_n_daemon.runtime.logging import MissionContext, configure_logging

    args = build_parser().parse_args(argv)
    # Tools print their results on stdout; their log lines go to stderr (`run` re-configures
    # logging for the daemon's own output).
    configure_logging("console", MissionContext(), "warning", stream=sys.stderr)
    try:
        return int(args.handler(args) or 0)
    except CommandError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
