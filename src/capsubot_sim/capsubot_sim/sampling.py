"""Simulated time in integer nanoseconds (the ROS clock's unit), the fixed sample grids on it, and
the samples one advance of the simulator produces (no rclpy)."""
from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import numpy as np

NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: float) -> int:
    """Seconds to integer nanoseconds, rounded to nearest."""
    return int(round(seconds * NS_PER_S))


@dataclasses.dataclass(frozen=True)
class StateSamples:
    """Capsule state on the state grid (SI; time_ns in ns, int64).

    voltage and force are right-continuous (at a step edge, the step that
    starts there), as the schedule defines them; friction and stuck come
    from the model, which at an instant where the force switches reports
    them with the force just before it.
    """

    time_ns: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    xi: np.ndarray
    xi_dot: np.ndarray
    force: np.ndarray
    friction: np.ndarray
    voltage: np.ndarray
    stuck: np.ndarray

    def __len__(self) -> int:
        return len(self.time_ns)


@dataclasses.dataclass(frozen=True)
class TrackingSamples:
    """Absolute marker positions on the camera grid (m; time_ns in ns)."""

    time_ns: np.ndarray
    housing: np.ndarray
    core: np.ndarray

    def __len__(self) -> int:
        return len(self.time_ns)


@dataclasses.dataclass(frozen=True)
class AdvanceResult:
    """Samples due in an advance, and the schedules that started in it."""

    states: StateSamples
    tracking: TrackingSamples
    activated: tuple[int, ...] = ()


class SampleGrid:
    """Instants k / rate (k integer) of the absolute clock, exact in ns.

    The rate is taken as a fraction (denominator up to 10**6), so 240 Hz
    gives instants floor(k * 10**9 / 240) ns with no accumulated drift.
    """

    def __init__(self, rate: float, start_ns: int):
        if not (math.isfinite(rate) and 0.0 < rate <= 1e6):
            raise ValueError(f'sample rate must be in (0, 1e6] Hz, got {rate!r}')
        fraction = Fraction(rate).limit_denominator(10**6)
        self.rate = float(fraction)
        self._numerator = fraction.numerator
        self._ns_per_count = NS_PER_S * fraction.denominator  # time(k) = k * this // numerator
        self.next_index = self.index_at_or_after(start_ns)

    def time_of(self, index: int) -> int:
        return index * self._ns_per_count // self._numerator

    def index_at_or_after(self, t_ns: int) -> int:
        return -((-t_ns * self._numerator) // self._ns_per_count)

    @property
    def next_time(self) -> int:
        return self.time_of(self.next_index)

    def take_until(self, t_ns: int) -> np.ndarray:
        """Instants from the next one up to and including t_ns (int64 array); moves on."""
        end = -((-(t_ns + 1) * self._numerator) // self._ns_per_count)  # first index past t_ns
        a, q = self._ns_per_count, self._numerator
        times = np.array([k * a // q for k in range(self.next_index, end)], dtype=np.int64)
        self.next_index = max(end, self.next_index)
        return times
