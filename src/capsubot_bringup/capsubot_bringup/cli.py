"""The `capsubot` command line: one entry point for every tool of the suite.

Each package contributes its subcommands through `add_subcommands(subparsers)`
in its own `cli.py`; a subcommand sets `func(args) -> int` (the exit code).
Those modules import their heavy dependencies inside `func`, so `capsubot
--help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMAND_MODULES = (
    'capsubot_sim.cli',
    'capsubot_driver.cli',
    'capsubot_controller.cli',
    'capsubot_bag.cli',
    'capsubot_calibration.cli',
    'capsubot_tracker.cli',
    'capsubot_bringup.commands',
)


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with the subcommands of every installed package."""
    parser = argparse.ArgumentParser(
        prog='capsubot',
        description='Run, simulate, control, record and analyse the capsule robot '
                    '(SI units: s, m, V, N).')
    subparsers = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for module_name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name != module_name:
                raise
            continue
        module.add_subcommands(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments and run the chosen subcommand."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
