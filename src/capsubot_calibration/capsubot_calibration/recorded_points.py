"""The measured points of recorded sweeps: one per stretch of constant command, its average velocity
x_t / t as `capsubot analyze` measures it (capsubot_bag.analysis), for identification and measured maps.

Each point names where it comes from (bag, topic, sequence numbers, times, flags). A damaged
stretch (capsubot_bag.analysis.stretches: messages missing that say what ran) is never a
point, and a recording with one is refused unless its damaged stretches are skipped.
"""
from __future__ import annotations

import math
import pathlib

import numpy as np

from capsubot_bag.analysis.loading import SCHEDULE_TOPIC, TRACKING_TOPIC, load_recording
from capsubot_bag.analysis.stretches import split_stretches
from capsubot_calibration.points import MeasuredPoints
from capsubot_common import names

# Whole PWM periods a stretch must span to count as a measured point (measured_points).
MIN_POINT_PERIODS = 3


class DamagedRecording(ValueError):
    """A recording with damaged stretches, named in the message (`damaged`: their descriptions)."""

    def __init__(self, bag, damaged: list[str]):
        self.damaged = damaged
        super().__init__(f'{bag}: {len(damaged)} damaged stretch(es), not fitted across: '
                         + '; '.join(damaged) + ' (record again, or --skip-damaged to leave them out)')


def measured_points(bag, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                    schedule_topic: str = SCHEDULE_TOPIC, min_periods: int = MIN_POINT_PERIODS,
                    skip_damaged: bool = False, namespace: str = names.ROOT) -> tuple[MeasuredPoints, list[str]]:
    """The measured average velocities of a recording as MeasuredPoints, and the damaged
    stretches left out (with skip_damaged; else DamagedRecording when there is one).

    One point per stretch of one driving schedule measured over at least min_periods whole
    periods after `settle` s: its period, duty, amplitude, x_t / t and that velocity's
    standard uncertainty (NaN when the scatter gave none); its origin names the bag, the
    stretch and its provenance. Raises ValueError when the bag has no such stretch.
    """
    stretches = split_stretches(load_recording(bag, tracking_topic, schedule_topic, namespace), settle)
    name = pathlib.Path(bag).name
    damaged = [f'stretch {s.index} ({s.start:.3f}-{s.end:.3f} s): {s.damaged}' for s in stretches if s.damaged]
    if damaged and not skip_damaged:
        raise DamagedRecording(bag, damaged)
    chosen = [(s, s.command, s.estimate) for s in stretches if s.command is not None and s.command.driving
              and s.estimate is not None and s.estimate.periods >= min_periods
              and math.isfinite(s.estimate.velocity)]
    if not chosen:
        raise ValueError(f'{bag}: no driving stretch measured over {min_periods} or more whole periods '
                         f'(after settling {settle:g} s)')
    uncertainty = [e.velocity_uncertainty for _, _, e in chosen]
    points = MeasuredPoints(
        period=np.array([c.period for _, c, _ in chosen]), duty=np.array([c.duty for _, c, _ in chosen]),
        amplitude=np.array([c.amplitude for _, c, _ in chosen]),
        velocity=np.array([e.velocity for _, _, e in chosen]),
        uncertainty=np.array([u if math.isfinite(u) and u > 0.0 else math.nan for u in uncertainty]),
        origin=tuple(f'{name} stretch {s.index}: {s.provenance()}' for s, _, _ in chosen))
    return points, [f'{name} {text}' for text in damaged]
