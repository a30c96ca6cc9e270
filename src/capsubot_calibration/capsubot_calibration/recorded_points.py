"""The measured points of recorded sweeps: one per stretch of constant command, its average velocity
x_t / t as `capsubot analyze` measures it (capsubot_bag.analysis), for identification and measured maps."""
from __future__ import annotations

import math
import pathlib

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
    chosen = [s for s in stretches if s.command.driving and s.estimate is not None
              and s.estimate.periods >= min_periods and math.isfinite(s.estimate.velocity)]
    if not chosen:
        raise ValueError(f'{bag}: no driving stretch measured over {min_periods} or more whole periods '
                         f'(after settling {settle:g} s)')
    uncertainty = [s.estimate.velocity_uncertainty for s in chosen]
    return MeasuredPoints(
        period=[s.command.period for s in chosen], duty=[s.command.duty for s in chosen],
        amplitude=[s.command.amplitude for s in chosen], velocity=[s.estimate.velocity for s in chosen],
        uncertainty=[u if math.isfinite(u) and u > 0.0 else math.nan for u in uncertainty],
        origin=tuple(f'{pathlib.Path(bag).name} stretch {s.index}' for s in chosen))
