"""The `alpha-n` subcommands; each module registers its parser and its handler."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from alpha_n_daemon import exit_codes
from alpha_n_daemon.config import AlphaNConfig, ConfigError, load_config


class CommandError(Exception):
    """A one-line failure to print (no traceback) with the exit code to leave with."""

    def __init__(self, message: str, code: int = exit_codes.USAGE):
        super().__init__(message)
        self.code = code


def load_config_or_exit(path: str) -> AlphaNConfig:
    """Every command that loads a config reports its problems the same way."""
    try:
        return load_config(path)
    except ConfigError as exc:
        report_config_error(exc)


def report_config_error(exc: ConfigError) -> NoReturn:
    count = len(exc.problems)
    print(
        f"error: {exc.source} is not a valid config ({count} problem{'s' * (count != 1)}):",
        file=sys.stderr,
    )
    for problem in exc.problems:
        print(f"  {problem}", file=sys.stderr)
    raise SystemExit(exit_codes.USAGE)


def add_config_argument(parser: argparse.ArgumentParser, required: bool = True) -> None:
    if required:
        parser.add_argument("--config", "-c", required=True, metavar="FILE",
                            help="the daemon's TOML config")
    else:
        parser.add_argument("--config", "-c", default="config.toml", metavar="FILE",
                            help="the daemon's TOML config (default: ./config.toml)")
