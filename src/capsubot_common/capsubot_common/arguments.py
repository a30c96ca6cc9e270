"""argparse helpers shared by the `capsubot` subcommands of every package (no rclpy, no numpy).

`bounded_float` and `positive_int` are argparse types whose errors name the allowed range;
`available_cores` is the default of the --jobs options; `command_group` lets several
packages add actions to one command group (`capsubot map build` comes from
capsubot_calibration, `capsubot map show|query` from capsubot_controller).
"""
from __future__ import annotations

import argparse
import math
import os
import weakref

_GROUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""The actions (subparsers) of each command group's parser, for command_group."""


def bounded_float(low: float, high: float = math.inf, *, low_inclusive: bool = False,
                  unit: str = ''):
    """An argparse type: a finite float above `low` (or at it) and below `high`.

    The error names the allowed range, e.g. "must be finite and > 0 s" or
    "must lie in the open interval (0, 1)"; argparse adds the argument's name.
    """
    suffix = f' {unit}' if unit else ''
    if math.isinf(high):
        rule = f'must be finite and {">=" if low_inclusive else ">"} {low:g}{suffix}'
    else:
        rule = (f'must lie in the {"half-open" if low_inclusive else "open"} interval '
                f'{"[" if low_inclusive else "("}{low:g}, {high:g}){suffix}')

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected a number, got {text!r}; {rule}') from None
        above = value >= low if low_inclusive else value > low
        if not (math.isfinite(value) and above and value < high):
            raise argparse.ArgumentTypeError(f'{rule}, got {text!r}')
        return value
    return parse


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count of points, processes, evaluations)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer >= 1, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be an integer >= 1, got {text!r}')
    return value


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity on Linux), the default of --jobs."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def command_group(subparsers, name: str, **options):
    """The actions of the command group `name` (`capsubot NAME ACTION ...`), made on first use.

    subparsers: the `capsubot` parser's subcommands; options (help, description) are those of
    the group's parser when this call makes it. Returns the group's subparsers, to which each
    package adds its actions with add_parser().
    """
    parser = subparsers.choices.get(name)
    if parser is None:
        parser = subparsers.add_parser(name, **options)
    actions = _GROUPS.get(parser)
    if actions is None:
        actions = parser.add_subparsers(dest=f'{name}_command', required=True, metavar='ACTION')
        _GROUPS[parser] = actions
    return actions
