"""The measured points of recorded sweeps: one per stretch of constant command, its average velocity
x_t / t as `capsubot analyze` measures it (capsubot_bag.analysis), for identification and measured maps."""
from __future__ import annotations

import math
import pathlib

import numpy as np

from capsubot_bag.analysis.loading import SCHEDULE_TOPIC, TRACKING_TOPIC, load_recording
from capsubot_bag.analysis.stretches import split_stretches
from capsubot_calibration.points import MeasuredPoints

# Whole PWM periods a stretch must span to count as a measured point (measured_points).
MIN_POINT_PERIODS = 3


def measured_points(bag, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                    schedule_topic: str = SCHEDULE_TOPIC, min_periods: int = MIN_POINT_PERIODS) -> MeasuredPoints:
    """The measured average velocities of a recording as MeasuredPoints.

    One point per driving stretch measured over at least min_periods whole
    periods after `settle` s: its period, duty, amplitude, x_t / t and that
    velocity's standard uncertainty (NaN when the scatter gave none).
    Raises ValueError when the bag has no such stretch.
    """
    stretches = split_stretches(load_recording(bag, tracking_topic, schedule_topic), settle)
    chosen = [(s, s.estimate) for s in stretches if s.command.driving and s.estimate is not None
              and s.estimate.periods >= min_periods and math.isfinite(s.estimate.velocity)]
    if not chosen:
        raise ValueError(f'{bag}: no driving stretch measured over {min_periods} or more whole periods '
                         f'(after settling {settle:g} s)')
    uncertainty = [e.velocity_uncertainty for _, e in chosen]
    return MeasuredPoints(
        period=np.array([s.command.period for s, _ in chosen]), duty=np.array([s.command.duty for s, _ in chosen]),
        amplitude=np.array([s.command.amplitude for s, _ in chosen]),
        velocity=np.array([e.velocity for _, e in chosen]),
        uncertainty=np.array([u if math.isfinite(u) and u > 0.0 else math.nan for u in uncertainty]),
        origin=tuple(f'{pathlib.Path(bag).name} stretch {s.index}' for s, _ in chosen))
