"""SCPI syntax for the supply emulator: headers in short or long form with optional nodes, the error
numbers of IEEE 488.2/SCPI, and the parameters (channel lists, numbers with suffixes, booleans)."""
from __future__ import annotations

import math
import re

ERROR_TEXT = {
    -100: 'Command error', -102: 'Syntax error', -104: 'Data type error',
    -108: 'Parameter not allowed', -109: 'Missing parameter', -113: 'Undefined header',
    -211: 'Trigger ignored', -213: 'Init ignored', -221: 'Settings conflict',
    -222: 'Data out of range', -223: 'Too much data', -224: 'Illegal parameter value',
    -350: 'Queue overflow',
}


class ScpiError(Exception):
    """An SCPI error: its number (e.g. -222) and what caused it."""

    def __init__(self, code: int, detail: str = ''):
        super().__init__(code, detail)
        self.code = code
        self.detail = detail


def mnemonic_forms(long_form: str) -> tuple[str, str]:
    """(short form, long form) of a mnemonic written as 'SOURce'."""
    short = ''.join(ch for ch in long_form if ch.isupper() or ch.isdigit() or ch == '*')
    return short, long_form.upper()


def compile_pattern(pattern: str) -> list[tuple[tuple[str, str], bool]]:
    """'[SOURce:]LIST:DWELl' -> [((SOUR, SOURCE), optional), ((LIST, LIST), False), ...]."""
    nodes = []
    for optional_name, name in re.findall(r'\[:?([A-Za-z*]+):?\]|([A-Za-z*]+)', pattern):
        nodes.append((mnemonic_forms(optional_name or name), bool(optional_name)))
    return nodes


def matches(nodes, parts, i=0, j=0) -> bool:
    """True when header parts (upper case) match a compiled pattern's nodes from node i, part j on."""
    if i == len(nodes):
        return j == len(parts)
    (short, long), optional = nodes[i]
    if j < len(parts) and parts[j] in (short, long):
        if matches(nodes, parts, i + 1, j + 1):
            return True
    return optional and matches(nodes, parts, i + 1, j)


def split_params(params: str) -> tuple[list[int] | None, list[str]]:
    """(channel numbers of a (@...) list or None, the other comma-separated arguments)."""
    channels = None
    found = re.search(r'\(@([^)]*)\)', params)
    if found:
        channels = []
        for item in found.group(1).split(','):
            item = item.strip()
            try:
                if ':' in item:
                    first, last = (int(x) for x in item.split(':'))
                    channels.extend(range(first, last + 1))
                else:
                    channels.append(int(item))
            except ValueError:
                raise ScpiError(-102, f'channel list {found.group(0)}') from None
        params = params[:found.start()] + params[found.end():]
    args = [a.strip() for a in params.split(',')]
    args = [a for a in args if a]
    return channels, args


def no_args(args: list[str]) -> None:
    if args:
        raise ScpiError(-108, ','.join(args))


def number(text: str, low: float, high: float, what: str, units: str = '') -> float:
    upper = text.upper()
    if upper in ('MIN', 'MINIMUM'):
        return low
    if upper in ('MAX', 'MAXIMUM'):
        return high
    match = re.match(r'^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)$', text)
    if match is None:
        raise ScpiError(-104, f'{what} {text!r}')
    value = float(match.group(1))
    suffix = match.group(2).upper()
    scale = {'': 1.0, units: 1.0, 'M' + units: 1e-3, 'U' + units: 1e-6}
    if suffix not in scale:
        raise ScpiError(-104, f'{what} suffix {suffix!r}')
    value *= scale[suffix]
    if not (math.isfinite(value) and low <= value <= high):
        raise ScpiError(-222, f'{what} {value:g} outside {low:g}..{high:g}')
    return value


def boolean(text: str) -> bool:
    upper = text.upper()
    if upper in ('1', 'ON'):
        return True
    if upper in ('0', 'OFF'):
        return False
    raise ScpiError(-224, text)


def one(args: list[str]) -> str:
    if not args:
        raise ScpiError(-109)
    if len(args) > 1:
        raise ScpiError(-108, ','.join(args[1:]))
    return args[0]


def nr3(value: float) -> str:
    return f'{value:+.8E}'
