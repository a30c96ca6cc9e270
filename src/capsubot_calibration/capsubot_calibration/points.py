"""Measured average velocities: points (period T s, duty tau, on-voltage U0 V, velocity V m/s and
optionally its standard uncertainty m/s), and the points table (CSV) a lab already has (no rclpy).

The points of recorded sweeps come from capsubot_calibration.recorded_points.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os
import pathlib
from collections.abc import Iterable

import numpy as np

CSV_COLUMNS = ('period_s', 'duty', 'amplitude_v', 'velocity_mps')
CSV_UNCERTAINTY = 'velocity_uncertainty_mps'


class PointsFileError(ValueError):
    """A points table that cannot be read; the message names the file, line and column."""


@dataclasses.dataclass(frozen=True)
class MeasuredPoints:
    """Measured average velocities, one entry per point (SI).

    period (s), duty (-), amplitude (on-voltage, V), velocity (m/s),
    uncertainty (standard uncertainty of velocity, m/s; NaN: not given),
    origin (where each point came from, e.g. 'points.csv:12' or 'bag stretch 3').
    """

    period: np.ndarray
    duty: np.ndarray
    amplitude: np.ndarray
    velocity: np.ndarray
    uncertainty: np.ndarray
    origin: tuple[str, ...]

    def __post_init__(self) -> None:
        arrays = {}
        for name in ('period', 'duty', 'amplitude', 'velocity', 'uncertainty'):
            array = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            array.setflags(write=False)
            arrays[name] = array
            object.__setattr__(self, name, array)
        sizes = {array.size for array in arrays.values()} | {len(self.origin)}
        if len(sizes) != 1:
            raise ValueError('period, duty, amplitude, velocity, uncertainty and origin must have one entry '
                             'per point')
        object.__setattr__(self, 'origin', tuple(str(text) for text in self.origin))
        checks = (('period', np.isfinite(self.period) & (self.period > 0.0), 'finite and > 0 s'),
                  ('duty', (self.duty > 0.0) & (self.duty < 1.0), 'in the open interval (0, 1)'),
                  ('amplitude', np.isfinite(self.amplitude) & (self.amplitude > 0.0), 'finite and > 0 V'),
                  ('velocity', np.isfinite(self.velocity), 'finite (m/s)'),
                  ('uncertainty', np.isnan(self.uncertainty) | (self.uncertainty > 0.0),
                   '> 0 m/s (or not given)'))
        for name, ok, rule in checks:
            if not np.all(ok):
                bad = int(np.flatnonzero(~ok)[0])
                raise ValueError(f'{name} must be {rule}, got {getattr(self, name)[bad]!r} '
                                 f'({self.origin[bad]})')

    def __len__(self) -> int:
        return self.period.size

    @property
    def has_uncertainties(self) -> bool:
        """True when every point has an uncertainty."""
        return len(self) > 0 and bool(np.all(np.isfinite(self.uncertainty)))

    def subset(self, index) -> MeasuredPoints:
        """The points at index (an index array or boolean mask)."""
        index = np.arange(len(self))[index]
        return MeasuredPoints(self.period[index], self.duty[index], self.amplitude[index],
                              self.velocity[index], self.uncertainty[index],
                              tuple(self.origin[i] for i in index))

    @staticmethod
    def concatenate(parts: Iterable[MeasuredPoints]) -> MeasuredPoints:
        parts = list(parts)

        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts]) if parts else np.zeros(0)

        return MeasuredPoints(joined('period'), joined('duty'), joined('amplitude'), joined('velocity'),
                              joined('uncertainty'), origin=tuple(o for p in parts for o in p.origin))


def read_points_csv(path: os.PathLike | str) -> MeasuredPoints:
    """A points table: columns period_s, duty, amplitude_v, velocity_mps[, velocity_uncertainty_mps].

    Other columns are ignored; an empty uncertainty cell means "not given".
    PointsFileError names the file, line and column of anything unreadable.
    """
    path = pathlib.Path(path)
    try:
        with path.open(newline='', encoding='utf-8') as handle:
            reader = csv.DictReader(handle)
            header = reader.fieldnames or []
            missing = [column for column in CSV_COLUMNS if column not in header]
            if missing:
                raise PointsFileError(f'{path}: missing column(s) {missing}; a points table has the columns '
                                      f'{", ".join(CSV_COLUMNS)}[, {CSV_UNCERTAINTY}] (SI units)')
            rows = []
            for row in reader:
                line = reader.line_num
                values = []
                for column in CSV_COLUMNS + ((CSV_UNCERTAINTY,) if CSV_UNCERTAINTY in header else ()):
                    text = (row.get(column) or '').strip()
                    if column == CSV_UNCERTAINTY and not text:
                        values.append(math.nan)
                        continue
                    try:
                        values.append(float(text))
                    except ValueError:
                        raise PointsFileError(f'{path}:{line}: column {column}: not a number: {text!r}') from None
                if len(values) == len(CSV_COLUMNS):
                    values.append(math.nan)
                rows.append((values, f'{path.name}:{line}'))
    except FileNotFoundError:
        raise PointsFileError(f'{path}: no such points file') from None
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise PointsFileError(f'{path}: cannot read the points table: {error}') from None
    if not rows:
        raise PointsFileError(f'{path}: no points (only a header)')
    table = np.array([values for values, _ in rows], dtype=np.float64)
    try:
        period, duty, amplitude, velocity, uncertainty = table.T
        return MeasuredPoints(period, duty, amplitude, velocity, uncertainty,
                              origin=tuple(origin for _, origin in rows))
    except ValueError as error:
        raise PointsFileError(f'{path}: {error}') from None


def write_points_csv(path: os.PathLike | str, points: MeasuredPoints) -> pathlib.Path:
    """Write points in the read_points_csv format (uncertainty column always present)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS + (CSV_UNCERTAINTY,))
        for row in zip(points.period, points.duty, points.amplitude, points.velocity, points.uncertainty, strict=True):
            writer.writerow(['' if not math.isfinite(value) else repr(float(value)) for value in row])
    return path
