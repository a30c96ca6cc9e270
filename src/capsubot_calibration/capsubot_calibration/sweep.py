"""Plans of sweep experiments (paper sect. 7): PWM commands and how long each is held (no rclpy).

A duty sweep holds one period T and steps the duty tau through a list (sect.
7.1, Figs. 7-9); a period sweep holds tau and steps T (sect. 7.2, Fig. 10).
Each point is held for a dwell time, then the output is stopped (amplitude 0).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One command of a sweep: period (s), duty (0..1), amplitude (V), held for dwell (s)."""

    period: float
    duty: float
    amplitude: float
    dwell: float


def _number(text: str, name: str, spec: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f'{name} {spec!r}: {text.strip()!r} is not a number') from None


def parse_values(spec: str, name: str) -> list[float]:
    """Values from 'start:stop:step' (stop included when the steps reach it) or 'a,b,c'."""
    text = spec.strip()
    if not text:
        raise ValueError(f'{name} is empty; give start:stop:step or a comma list')
    if ':' in text:
        parts = text.split(':')
        if len(parts) != 3:
            raise ValueError(f'{name} {spec!r}: a range is start:stop:step')
        start, stop, step = (_number(part, name, spec) for part in parts)
        if not step > 0.0 or stop < start:
            raise ValueError(f'{name} {spec!r}: a range needs step > 0 and stop >= start')
        count = int(math.floor((stop - start) / step + 1e-9)) + 1
        return [round(start + i * step, 12) for i in range(count)]
    return [_number(part, name, spec) for part in text.split(',') if part.strip()]


def _check(values: Sequence[float], name: str, low: float, high: float | None, unit: str) -> None:
    for value in values:
        inside = math.isfinite(value) and value > low and (high is None or value < high)
        if not inside:
            bound = f'in ({low}, {high})' if high is not None else f'> {low}'
            raise ValueError(f'{name} {value}{unit} must be {bound}')


def plan(*, amplitude: float, dwell: float, period: float | None = None,
         duties: Sequence[float] = (), duty: float | None = None,
         periods: Sequence[float] = ()) -> list[SweepPoint]:
    """The points of a duty sweep (period + duties) or a period sweep (duty + periods)."""
    if not (math.isfinite(amplitude) and amplitude > 0.0):
        raise ValueError(f'amplitude {amplitude} V must be > 0')
    if not (math.isfinite(dwell) and dwell > 0.0):
        raise ValueError(f'dwell {dwell} s must be > 0')
    if period is not None and duties and duty is None and not periods:
        _check([period], 'period', 0.0, None, ' s')
        _check(duties, 'duty', 0.0, 1.0, '')
        return [SweepPoint(period, d, amplitude, dwell) for d in duties]
    if duty is not None and periods and period is None and not duties:
        _check([duty], 'duty', 0.0, 1.0, '')
        _check(periods, 'period', 0.0, None, ' s')
        return [SweepPoint(p, duty, amplitude, dwell) for p in periods]
    raise ValueError('give either --period with --duties (duty sweep) or --duty with --periods (period sweep)')


def total_time(points: Sequence[SweepPoint]) -> float:
    """Seconds the sweep takes (simulated seconds when run on simulated time)."""
    return sum(p.dwell for p in points)
