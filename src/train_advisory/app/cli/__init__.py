"""Command line: ``train-advisory <command>``, one module per command; each only translates
arguments and files to core calls and results to files and text.

Bad input (an :class:`~train_advisory.errors.InputError`) and an output that could not be written
(an :class:`~train_advisory.errors.OutputError`: full disk, file-size limit, permission, I/O
error; the previous file is left as it was) are one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from train_advisory.app.cli import bag_reindex, calibrate, demo, generate_runs, optimize, simulate, stack
from train_advisory.errors import InputError, OutputError

COMMANDS = (simulate, optimize, stack, calibrate, demo, bag_reindex, generate_runs)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="train-advisory", description="Energy-optimal driver advisory system")
    sub = parser.add_subparsers(dest="cmd", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (InputError, OutputError) as exc:
        print(f"train-advisory: error: {exc}", file=sys.stderr)
        return 2


__all__ = ["build_parser", "main"]
