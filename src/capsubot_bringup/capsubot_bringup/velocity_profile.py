"""Velocity profiles for `capsubot drive` (no ROS imports).

A profile is a comma-separated list of `velocity:duration` stretches, velocity
in m/s (sign = direction) and duration in s, e.g. `+0.02:10,0:3,-0.02:10`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Stretch:
    """Drive at `velocity` (m/s) for `duration` (s)."""

    velocity: float
    duration: float


def parse_profile(text: str) -> list[Stretch]:
    """Parse `v:t,v:t,...`; ValueError names the bad stretch and the rule."""
    stretches = []
    for index, item in enumerate(text.split(','), start=1):
        item = item.strip()
        parts = item.split(':')
        if len(parts) != 2:
            raise ValueError(f'profile stretch {index} {item!r}: expected VELOCITY:SECONDS, '
                             'e.g. +0.02:10')
        try:
            velocity, duration = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f'profile stretch {index} {item!r}: velocity (m/s) and duration (s) '
                             'must be numbers') from None
        if not math.isfinite(velocity):
            raise ValueError(f'profile stretch {index}: velocity must be finite, got {parts[0]}')
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f'profile stretch {index}: duration must be > 0 s, got {parts[1]}')
        stretches.append(Stretch(velocity, duration))
    return stretches


def profile_duration(stretches: list[Stretch]) -> float:
    """Total time of a profile in s."""
    return sum(s.duration for s in stretches)


def stretch_at(stretches: list[Stretch], elapsed: float) -> int | None:
    """Index of the stretch `elapsed` s into the profile; None once it is over."""
    start = 0.0
    for index, stretch in enumerate(stretches):
        if elapsed < start + stretch.duration:
            return index
        start += stretch.duration
    return None


def velocity_at(stretches: list[Stretch], elapsed: float) -> float | None:
    """Commanded velocity `elapsed` s into the profile; None once it is over."""
    index = stretch_at(stretches, elapsed)
    return None if index is None else stretches[index].velocity


def stretch_label(stretches: list[Stretch], index: int) -> str:
    """'stretch 2/3 (+0.015 m/s for 10 s)': a stretch as a step of the experiment."""
    stretch = stretches[index]
    return f'stretch {index + 1}/{len(stretches)} ({stretch.velocity:+.4g} m/s for {stretch.duration:g} s)'
