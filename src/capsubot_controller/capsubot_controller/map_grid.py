"""The grid of a velocity map: every period of a whole number of supply steps in [period_min,
period_max] and, for each, every whole number of on-steps (no rclpy)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from capsubot_controller.defaults import DEFAULT_PERIOD_MAX, DEFAULT_PERIOD_MIN, DEFAULT_STEP


def _whole_steps(value: float, step: float, name: str) -> int:
    """`value` as a whole number of `step`s; ValueError naming `name` otherwise."""
    steps = round(value / step)
    if not math.isclose(steps * step, value, rel_tol=1e-6, abs_tol=1e-12):
        raise ValueError(f'{name} = {value!r} s is not a whole number of steps of {step!r} s')
    return int(steps)


@dataclasses.dataclass(frozen=True)
class MapGrid:
    """Periods on the supply's step grid (s) and all whole on-step counts per period."""

    period_min: float = DEFAULT_PERIOD_MIN
    period_max: float = DEFAULT_PERIOD_MAX
    step: float = DEFAULT_STEP

    def __post_init__(self) -> None:
        for name in ('period_min', 'period_max', 'step'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a finite number > 0 s, got {value!r}')
        min_steps = _whole_steps(self.period_min, self.step, 'period_min')
        max_steps = _whole_steps(self.period_max, self.step, 'period_max')
        if min_steps < 2:
            raise ValueError(f'period_min must be at least 2 steps ({2 * self.step!r} s) so that '
                             f'one on-step and one off-step fit, got {self.period_min!r} s')
        if max_steps < min_steps:
            raise ValueError(f'period_max ({self.period_max!r} s) must be >= period_min '
                             f'({self.period_min!r} s)')

    @property
    def period_steps_range(self) -> tuple[int, int]:
        """Smallest and largest period in steps (inclusive)."""
        return (round(self.period_min / self.step), round(self.period_max / self.step))

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(period_steps, on_steps) of every point, period-major, on-steps ascending."""
        low, high = self.period_steps_range
        period_steps = np.concatenate([np.full(n - 1, n, dtype=np.int64)
                                       for n in range(low, high + 1)])
        on_steps = np.concatenate([np.arange(1, n, dtype=np.int64) for n in range(low, high + 1)])
        return period_steps, on_steps

    @property
    def size(self) -> int:
        """Number of points: sum over periods of n - 1."""
        low, high = self.period_steps_range
        return (low + high - 2) * (high - low + 1) // 2

    def as_dict(self) -> dict:
        return {'period_min': self.period_min, 'period_max': self.period_max, 'step': self.step}
