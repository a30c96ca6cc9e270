"""PWM command -> voltage schedule on the supply's time grid (no rclpy).

The programmable supply of the paper (sect. 6.1, eq. 14) outputs piecewise
constant voltages on a fixed step (1 ms by default). A PWM command (period T
in s, duty tau in (0, 1), amplitude U0 in V) is quantised onto that grid:

    period_steps = round_half_up(T / step)
    on_steps     = round_half_up(tau * period_steps)

`round_half_up(x)` is floor(x + 1/2) after snapping x to the nearest integer
+ 1/2 when it lies within a relative 1e-9 of it, so that floating-point
noise never decides a tie (0.06 / 0.001 = 59.99999999999999 gives 60,
0.0605 / 0.001 gives 61). A period under 2 steps, a duty that rounds to no
pulse (on_steps == 0) or to no off-time (on_steps == period_steps) is a
`ValueError` naming the field and the allowed range, never a silent zero.

Times on the grid are integer nanoseconds (`*_ns`) so that period boundaries
computed far from the first start never drift.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

NANOSECONDS_PER_SECOND = 1_000_000_000
_TIE_TOLERANCE = 1e-9


def round_half_up(value: float) -> int:
    """Nearest integer, halves rounded up, float noise within 1e-9 (relative) ignored."""
    if not math.isfinite(value):
        raise ValueError(f'cannot round {value!r} to a whole number of steps')
    nearest_half = math.floor(value) + 0.5
    if abs(value - nearest_half) <= _TIE_TOLERANCE * max(1.0, abs(value)):
        return math.floor(value) + 1
    return math.floor(value + 0.5)


def seconds_to_ns(seconds: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded to nearest."""
    return round(seconds * NANOSECONDS_PER_SECOND)


def step_to_ns(step: float) -> int:
    """The grid step in integer nanoseconds; ValueError unless a positive whole number of ns."""
    if not math.isfinite(step) or step <= 0.0:
        raise ValueError(f'step must be a positive number of seconds, got {step!r}')
    step_ns = seconds_to_ns(step)
    if step_ns < 1 or abs(step_ns - step * NANOSECONDS_PER_SECOND) > 1e-3:
        raise ValueError(f'step {step!r} s must be a whole number of nanoseconds (>= 1 ns)')
    return step_ns


@dataclass(frozen=True)
class PwmSchedule:
    """One period of a PWM on the step grid: `on_steps` at `amplitude` V, then 0 V.

    `requested_*` are the command's values; `period`, `duty` what the grid gives.
    """

    step: float
    period_steps: int
    on_steps: int
    amplitude: float
    requested_period: float
    requested_duty: float

    @property
    def step_ns(self) -> int:
        return step_to_ns(self.step)

    @property
    def period_ns(self) -> int:
        return self.period_steps * self.step_ns

    @property
    def on_ns(self) -> int:
        return self.on_steps * self.step_ns

    @property
    def off_steps(self) -> int:
        return self.period_steps - self.on_steps

    @property
    def period(self) -> float:
        """Achieved period (s) = period_steps * step."""
        return self.period_ns / NANOSECONDS_PER_SECOND

    @property
    def duty(self) -> float:
        """Achieved duty = on_steps / period_steps."""
        return self.on_steps / self.period_steps

    @property
    def on_time(self) -> float:
        """Seconds at `amplitude` in each period."""
        return self.on_ns / NANOSECONDS_PER_SECOND

    @property
    def off_time(self) -> float:
        """Seconds at 0 V in each period."""
        return (self.period_ns - self.on_ns) / NANOSECONDS_PER_SECOND

    def voltages(self) -> list[float]:
        """Volts, one sample per step for one period."""
        return [self.amplitude] * self.on_steps + [0.0] * self.off_steps

    def same_output(self, other: PwmSchedule | None) -> bool:
        """True when `other` outputs exactly the same samples on the same grid."""
        return (other is not None and self.step_ns == other.step_ns
                and self.period_steps == other.period_steps
                and self.on_steps == other.on_steps and self.amplitude == other.amplitude)


def duty_range(period_steps: int) -> tuple[float, float]:
    """Duties [low, high) that round to 1..period_steps-1 on-steps."""
    return 0.5 / period_steps, (period_steps - 0.5) / period_steps


def quantise(period: float, duty: float, amplitude: float, step: float = 0.001) -> PwmSchedule:
    """Quantise a PWM (period s, duty in (0,1), amplitude V >= 0) onto the `step` (s) grid.

    Raises ValueError naming the field and its allowed range when the PWM
    cannot be represented (see the module docstring for the rounding rule).
    """
    step_to_ns(step)
    if not math.isfinite(period) or period <= 0.0:
        raise ValueError(f'period must be a finite number of seconds > 0, got {period!r}')
    if not math.isfinite(duty) or not 0.0 < duty < 1.0:
        raise ValueError(f'duty must be in (0, 1), got {duty!r}')
    if not math.isfinite(amplitude) or amplitude < 0.0:
        raise ValueError(f'amplitude must be a finite voltage >= 0 V, got {amplitude!r}')
    period_steps = round_half_up(period / step)
    if period_steps < 2:
        raise ValueError(
            f'period {period:g} s rounds to {period_steps} step(s) of {step:g} s; '
            f'at least 2 steps are needed (period >= {1.5 * step:g} s)')
    on_steps = round_half_up(duty * period_steps)
    low, high = duty_range(period_steps)
    if on_steps == 0:
        raise ValueError(
            f'duty {duty:g} rounds to no pulse (0 of {period_steps} steps); '
            f'allowed duty at period {period:g} s: [{low:.6g}, {high:.6g})')
    if on_steps >= period_steps:
        raise ValueError(
            f'duty {duty:g} rounds to no off-time ({on_steps} of {period_steps} steps); '
            f'allowed duty at period {period:g} s: [{low:.6g}, {high:.6g})')
    return PwmSchedule(step=step, period_steps=period_steps, on_steps=on_steps,
                       amplitude=float(amplitude), requested_period=float(period),
                       requested_duty=float(duty))


def next_boundary_ns(running_start_ns: int, running_period_ns: int, earliest_ns: int) -> int:
    """First period boundary running_start + k*period (k >= 0 integer) at or after `earliest_ns`."""
    if running_period_ns <= 0:
        raise ValueError(f'running period must be > 0 ns, got {running_period_ns}')
    if earliest_ns <= running_start_ns:
        return running_start_ns
    periods = -((running_start_ns - earliest_ns) // running_period_ns)  # ceil division
    return running_start_ns + periods * running_period_ns


def phase_at_ns(start_ns: int, period_ns: int, time_ns: int) -> int:
    """Nanoseconds since the last period boundary at `time_ns` (start_ns <= time_ns)."""
    return (time_ns - start_ns) % period_ns


def run_lengths(voltages: list[float]) -> list[tuple[float, int]]:
    """Compress samples into (volts, count) runs, e.g. a PWM into [(U0, on), (0, off)]."""
    runs: list[tuple[float, int]] = []
    for volts in voltages:
        if runs and runs[-1][0] == volts:
            runs[-1] = (volts, runs[-1][1] + 1)
        else:
            runs.append((volts, 1))
    return runs
