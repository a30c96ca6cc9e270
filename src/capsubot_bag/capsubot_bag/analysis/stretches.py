"""A recording cut into stretches of constant command, each with its average velocity (paper sect. 7).

In each stretch, after a settling time, the average velocity is measured as the paper
does, V = x_t / t (housing displacement over the time, taken over whole PWM periods), and
also as the least-squares slope of the housing position sampled once per period
(stroboscopically, which removes the motion within a period), with its standard error.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

from .loading import Command, Recording


@dataclasses.dataclass
class VelocityEstimate:
    """Average velocity over [t_start, t_end] (s), the window after settling.

    velocity: x_t / t over whole periods (m/s); velocity_uncertainty: its standard
    uncertainty from the scatter of the once-per-period positions about their line
    (sqrt(2) s / t, m/s); slope and slope_stderr: least-squares slope of those
    positions and its standard error (m/s); periods: whole periods in the window
    (0 for a stopped output, where the raw samples are used instead).
    """

    t_start: float
    t_end: float
    displacement: float
    velocity: float
    velocity_uncertainty: float
    slope: float
    slope_stderr: float
    periods: int
    samples: int


def _line_fit(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float]:
    """(slope, its standard error, residual standard deviation) of x against t."""
    if len(t) < 3:
        return math.nan, math.nan, math.nan
    result = stats.linregress(t, x)
    residual = x - (result.intercept + result.slope * t)
    residual_std = math.sqrt(float(residual @ residual) / (len(t) - 2))
    return float(result.slope), float(result.stderr), residual_std


def measure_velocity(time: np.ndarray, position: np.ndarray, t_start: float, t_end: float,
                     period: float | None) -> VelocityEstimate | None:
    """Average velocity of `position` (m) sampled at `time` (s) in [t_start, t_end].

    With a period (s) the window is cut to whole periods and positions are
    interpolated at the period boundaries; without one (stopped output) the raw
    samples are used. None when the window holds no whole period or too few samples.
    """
    inside = (time >= t_start) & (time <= t_end)
    if np.count_nonzero(inside) < 2:
        return None
    t_start = max(t_start, float(time[inside][0])) if period is None else t_start
    if period is not None and period > 0.0:
        periods = int(math.floor((t_end - t_start) / period + 1e-9))
        if periods < 1 or t_start < time[0]:
            return None
        boundaries = t_start + period * np.arange(periods + 1)
        strobe = np.interp(boundaries, time, position)
        duration = boundaries[-1] - boundaries[0]
        displacement = float(strobe[-1] - strobe[0])
        slope, slope_stderr, residual_std = _line_fit(boundaries, strobe)
    else:
        periods = 0
        t_window, x_window = time[inside], position[inside]
        duration = float(t_window[-1] - t_window[0])
        if duration <= 0.0:
            return None
        displacement = float(x_window[-1] - x_window[0])
        slope, slope_stderr, residual_std = _line_fit(t_window, x_window)
        boundaries = t_window
    velocity = displacement / duration
    return VelocityEstimate(
        t_start=float(boundaries[0]), t_end=float(boundaries[-1]), displacement=displacement,
        velocity=velocity, velocity_uncertainty=math.sqrt(2.0) * residual_std / duration,
        slope=slope, slope_stderr=slope_stderr, periods=periods,
        samples=int(np.count_nonzero(inside)))


@dataclasses.dataclass
class Stretch:
    """A stretch of constant command from `start` to `end` (s) and its measured velocity."""

    index: int
    start: float
    end: float
    command: Command
    estimate: VelocityEstimate | None

    def row(self) -> dict:
        """Flat table row (SI; NaN where not measured)."""
        estimate = self.estimate
        nan = math.nan
        return {
            'stretch': self.index,
            'start_s': self.start,
            'end_s': self.end,
            'driving': self.command.driving,
            'period_s': self.command.period if self.command.driving else nan,
            'duty': self.command.duty if self.command.driving else nan,
            'amplitude_V': self.command.amplitude if self.command.driving else 0.0,
            'window_start_s': estimate.t_start if estimate else nan,
            'window_end_s': estimate.t_end if estimate else nan,
            'periods': estimate.periods if estimate else 0,
            'displacement_m': estimate.displacement if estimate else nan,
            'velocity_m_s': estimate.velocity if estimate else nan,
            'velocity_uncertainty_m_s': estimate.velocity_uncertainty if estimate else nan,
            'slope_m_s': estimate.slope if estimate else nan,
            'slope_stderr_m_s': estimate.slope_stderr if estimate else nan,
        }


def merge_commands(commands: Sequence[Command]) -> list[Command]:
    """Consecutive commands that are the same (e.g. re-sent) merged into the first one."""
    merged: list[Command] = []
    for command in commands:
        if merged and merged[-1].same_command(command):
            continue
        merged.append(command)
    return merged


def split_stretches(recording: Recording, settle: float = 0.0) -> list[Stretch]:
    """Stretches of constant command, each measured after `settle` seconds (>= 0)."""
    if not settle >= 0.0:
        raise ValueError(f'settle {settle} must be >= 0 s')
    commands = merge_commands(recording.commands)
    last_sample = float(recording.time[-1])
    stretches: list[Stretch] = []
    for index, command in enumerate(commands):
        end = commands[index + 1].start if index + 1 < len(commands) else last_sample
        if end <= command.start:
            continue
        estimate = measure_velocity(recording.time, recording.housing, command.start + settle, end,
                                    command.period if command.driving else None)
        stretches.append(Stretch(len(stretches), command.start, end, command, estimate))
    return stretches
