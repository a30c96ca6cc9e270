"""Lookup map of the steady-state velocity V(T, tau): build (from a model or from measurements), save, load.

The map covers exactly the commands the supply can produce (paper sect. 6.1:
a voltage list on a fixed time step, 1 ms by default): every period of a whole
number n of steps in [period_min, period_max] and, for each, every whole
number of on-steps k = 1..n-1, i.e. duty k/n. For each point it holds the
average velocity V (m/s, paper eq. 6), whether it is known (`converged`:
unknown points are kept for inspection but never chosen), and a cost that
breaks ties between points of equal V.

Two sources (`VelocityMap.source`, recorded in the file):

* a model (`build`): V is the model's evaluation (capsubot_sim.model.
  evaluate_grid) for the map's ModelParams (the ideal model of the paper or
  an identified one, e.g. with coil lag): the steady state, or where no
  periodic orbit converges the long-run average over whole periods;
  `converged` says whether V is known (not where the motion diverges or
  leaves the model's validity, e.g. force_gradient * xi <= -1), and the cost
  is the energy per metre (J/m: solenoid work per period over |distance per
  period|);
* measurements (`build_measured`): V interpolated linearly between measured
  points (a table or recorded sweeps) where no model fits, known only inside
  what the points cover, and the cost the on-time per metre (s/m: duty /
  |V|; the energy is not measured, and at a fixed on-voltage the coil's
  energy grows with the on-time). Its model_params are null.

File format (`FORMAT_NAME`, version `FORMAT_VERSION`): one zip archive, the
layout of numpy's .npz, with a UTF-8 JSON member `header.json` (format name
and version, grid, source, model parameters (null for a measured map),
amplitude, nominal voltage, code version, creation time, units) and one .npy
member per per-point array. Why: a single self-describing file, arrays
stored exactly (float64, no text round trip) and compressed, no pickle
anywhere (loading cannot execute code), and readable without this package:
`numpy.load(path)['velocity']`, and the header with any zip tool (`unzip -p
map.npz header.json`). Version 1 files (ideal model only) are still read.
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import json
import math
import os
import pathlib
import subprocess
import tempfile
import zipfile
from typing import Callable, Mapping, Sequence

import numpy as np

from capsubot_controller.defaults import DEFAULT_AMPLITUDE, DEFAULT_PERIOD_MAX, DEFAULT_PERIOD_MIN, DEFAULT_STEP

FORMAT_NAME = 'capsubot.velocity_map'
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
HEADER_MEMBER = 'header.json'
#: Map sources (VelocityMap.source['kind']).
SOURCE_MODEL, SOURCE_MEASURED = 'model', 'measured'
#: Unit of the cost array of each source.
COST_UNIT = {SOURCE_MODEL: 'J/m', SOURCE_MEASURED: 's/m (on-time per metre)'}
#: Periods a map point's steady state may take, and no second try from rest
#: when the warm start from a neighbour fails: a motion that settles only
#: later (half a minute at 0.1 s), or not near its neighbours' orbits, is of
#: no use to the controller. The ideal model's default map needs at most 171
#: periods and no retry (the same map, bit for bit, as with the defaults of
#: steady_state_grid); for an electromechanical model it halves the cost of
#: the points around a resonance that a force gradient excites.
MAP_MAX_PERIODS = 300
#: Where no periodic orbit converges within MAP_MAX_PERIODS, V is the long-run average over
#: MAP_AVERAGE_BLOCKS blocks of MAP_BLOCK_PERIODS whole periods that follow.
MAP_AVERAGE_BLOCKS = 10
MAP_BLOCK_PERIODS = 20

#: Per-point arrays stored in the file: name -> (numpy dtype kind, unit of a model map).
ARRAYS: Mapping[str, tuple[str, str]] = {
    'period_steps': ('i', 'steps'),
    'on_steps': ('i', 'steps'),
    'period': ('f', 's'),
    'duty': ('f', '1'),
    'velocity': ('f', 'm/s'),
    'converged': ('b', 'bool'),
    'periods_to_converge': ('i', 'periods'),
    'residual': ('f', 'model units'),
    'energy_per_metre': ('f', 'J/m'),
}


_RELATIVE_TOLERANCE = 1e-9
#: m per period: below this the housing counts as not moving (energy per metre inf).
STILL_DISTANCE = 1e-12


class MapFileError(ValueError):
    """A map file that is malformed, of another format version, or built for other parameters."""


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


def code_version() -> str:
    """Package version, plus `git describe` of the source tree when it is a git checkout."""
    try:
        from importlib.metadata import version
        text = f'capsubot_controller {version("capsubot_controller")}'
    except Exception:  # not installed as a distribution (e.g. run from a bare tree)
        text = 'capsubot_controller (unknown version)'
    try:
        # GIT_OPTIONAL_LOCKS=0: --dirty must not refresh (lock) the index of a checkout
        # someone is committing in.
        described = subprocess.run(
            ['git', 'describe', '--always', '--dirty', '--tags'],
            cwd=pathlib.Path(__file__).resolve().parent, capture_output=True, text=True,
            timeout=5, check=False, env={**os.environ, 'GIT_OPTIONAL_LOCKS': '0'})
        if described.returncode == 0 and described.stdout.strip():
            text += f' (git {described.stdout.strip()})'
    except (OSError, subprocess.SubprocessError):
        pass
    return text


@dataclasses.dataclass(frozen=True, eq=False)
class VelocityMap:
    """V(T, tau) over a `MapGrid` for one robot at one supply amplitude.

    params: the model it was computed with (capsubot_sim.model.ModelParams),
    None for a map of measurements; amplitude: the on-voltage U0 (V); source:
    what it was built from ({'kind': 'model'} or {'kind': 'measured', ...}).
    Arrays are per point (see `ARRAYS`); `period` in s, `velocity` in m/s,
    `energy_per_metre` the cost (J/m for a model map, inf where the point
    does not move, NaN where unknown; s/m on-time per metre for a measured
    map). They are checked against the grid and made read-only.
    """

    grid: MapGrid
    params: object  # capsubot_sim.model.ModelParams, or None for a measured map
    amplitude: float        # V, the supply's on-voltage U0
    arrays: Mapping[str, np.ndarray]
    code_version: str
    created: str  # ISO 8601, UTC
    source: Mapping = dataclasses.field(default_factory=lambda: {'kind': SOURCE_MODEL})

    def __post_init__(self) -> None:
        kind = self.source.get('kind') if isinstance(self.source, Mapping) else None
        if kind not in COST_UNIT:
            raise MapFileError(f'map source kind must be one of {sorted(COST_UNIT)}, got {kind!r}')
        if (kind == SOURCE_MODEL) != (self.params is not None):
            raise MapFileError('a model map needs its model parameters, a measured map has none')
        _check_arrays(self.grid, self.arrays)
        for array in self.arrays.values():
            array.setflags(write=False)

    def __len__(self) -> int:
        return self.grid.size

    period_steps = property(lambda self: self.arrays['period_steps'], doc='period in steps')
    on_steps = property(lambda self: self.arrays['on_steps'], doc='on-time in steps')
    period = property(lambda self: self.arrays['period'], doc='T, s')
    duty = property(lambda self: self.arrays['duty'], doc='tau = on_steps / period_steps')
    velocity = property(lambda self: self.arrays['velocity'], doc='V, m/s (NaN: unconverged)')
    converged = property(lambda self: self.arrays['converged'], doc='periodic orbit found')
    periods_to_converge = property(lambda self: self.arrays['periods_to_converge'],
                                   doc='periods the model needed')
    residual = property(lambda self: self.arrays['residual'], doc='model residual at the end')
    energy_per_metre = property(lambda self: self.arrays['energy_per_metre'], doc='J/m')

    @property
    def measured(self) -> bool:
        """True for a map interpolated from measurements (no model)."""
        return self.source['kind'] == SOURCE_MEASURED

    @property
    def nominal_voltage(self) -> float | None:
        """V giving the force F0 (the model's), None for a measured map."""
        return None if self.params is None else self.params.nominal_voltage

    @property
    def force(self) -> float | None:
        """Solenoid force while on at xi = 0 (N): the model's force at the amplitude; None if measured."""
        return None if self.params is None else abs(self.params.force_at_voltage(self.amplitude))

    def header(self) -> dict:
        """The JSON header written to the file."""
        cost_unit = COST_UNIT[self.source['kind']]
        return {
            'format': FORMAT_NAME,
            'format_version': FORMAT_VERSION,
            'created': self.created,
            'code_version': self.code_version,
            'source': dict(self.source),
            'model_params': None if self.params is None else self.params.as_dict(),
            'amplitude': self.amplitude,
            'nominal_voltage': self.nominal_voltage,
            'force': self.force,
            'grid': {**self.grid.as_dict(), 'points': len(self)},
            'arrays': {name: {'unit': cost_unit if name == 'energy_per_metre' else unit,
                              'dtype': str(self.arrays[name].dtype),
                              'shape': list(self.arrays[name].shape)}
                       for name, (_, unit) in ARRAYS.items()},
            'converged_points': int(np.count_nonzero(self.arrays['converged'])),
        }

    def save(self, path: os.PathLike | str) -> pathlib.Path:
        """Write the map file atomically (temporary file + rename); returns the path."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix='.tmp')
        try:
            with os.fdopen(handle, 'wb') as stream, \
                    zipfile.ZipFile(stream, 'w', compression=zipfile.ZIP_DEFLATED) as archive:
                archive.writestr(HEADER_MEMBER, json.dumps(self.header(), indent=2) + '\n')
                for name in ARRAYS:
                    buffer = io.BytesIO()
                    np.lib.format.write_array(buffer, np.ascontiguousarray(self.arrays[name]),
                                              allow_pickle=False)
                    archive.writestr(name + '.npy', buffer.getvalue())
            os.replace(temporary, path)
        except BaseException:
            pathlib.Path(temporary).unlink(missing_ok=True)
            raise
        return path


def _check_arrays(grid: MapGrid, arrays: Mapping[str, np.ndarray]) -> None:
    """Every array present, 1-D, of the grid's length and kind, and the grid columns exact."""
    missing = [name for name in ARRAYS if name not in arrays]
    if missing:
        raise MapFileError(f'map arrays missing: {", ".join(missing)}')
    for name, (kind, _) in ARRAYS.items():
        array = arrays[name]
        if not isinstance(array, np.ndarray) or array.shape != (grid.size,):
            shape = getattr(array, 'shape', None)
            raise MapFileError(f'map array {name!r} has shape {shape}, '
                               f'the grid needs ({grid.size},)')
        if array.dtype.kind != kind:
            raise MapFileError(f'map array {name!r} has dtype {array.dtype}, '
                               f'expected kind {kind!r}')
    period_steps, on_steps = grid.points()
    if not (np.array_equal(arrays['period_steps'], period_steps)
            and np.array_equal(arrays['on_steps'], on_steps)):
        raise MapFileError('map points (period_steps, on_steps) do not match the grid')
    if not np.allclose(arrays['period'], period_steps * grid.step, rtol=1e-12, atol=0):
        raise MapFileError('map array period does not equal period_steps * step')
    if not np.allclose(arrays['duty'], on_steps / period_steps, rtol=1e-12, atol=0):
        raise MapFileError('map array duty does not equal on_steps / period_steps')
    converged = arrays['converged']
    if not np.all(np.isfinite(arrays['velocity'][converged])):
        raise MapFileError('map array velocity is not finite at a converged point')


def _energy_per_metre(solenoid_work: np.ndarray, distance: np.ndarray,
                      converged: np.ndarray) -> np.ndarray:
    """J/m: solenoid work per period / |distance per period|.

    inf where the housing moves less than `STILL_DISTANCE` per period (it
    sticks: the model's distance there is round-off, ~1e-50 m), NaN where the
    point did not converge.
    """
    moving = np.abs(distance) > STILL_DISTANCE
    with np.errstate(divide='ignore', invalid='ignore'):
        cost = np.where(moving, solenoid_work / np.where(moving, np.abs(distance), 1.0), np.inf)
    return np.where(converged, cost, np.nan)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


def _check_amplitude(amplitude: float) -> float:
    if isinstance(amplitude, bool) or not isinstance(amplitude, (int, float)) or not math.isfinite(amplitude) \
            or amplitude <= 0:
        raise ValueError(f'amplitude must be a finite number > 0 V, got {amplitude!r}')
    return float(amplitude)


def build(params=None, grid: MapGrid | None = None, *, amplitude: float = DEFAULT_AMPLITUDE, jobs: int = 1,
          progress: Callable[[int], None] | None = None) -> VelocityMap:
    """Compute the map with the model.

    params: capsubot_sim.model.ModelParams (Table 1 and the ideal solenoid
    when None; nominal_voltage and the force law are the model's);
    amplitude: the on-voltage (V); jobs: worker processes for the model;
    progress: called with the number of points done so far.
    """
    from capsubot_sim.model import ModelParams, evaluate_grid

    params = ModelParams() if params is None else params
    grid = MapGrid() if grid is None else grid
    amplitude = _check_amplitude(amplitude)
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f'jobs must be an integer >= 1, got {jobs!r}')
    period_steps, on_steps = grid.points()
    period = period_steps * grid.step
    duty = on_steps / period_steps
    result = evaluate_grid(params, period, duty, amplitude=amplitude, jobs=jobs, progress=progress,
                           max_periods=MAP_MAX_PERIODS, retry_from_rest=False, average_blocks=MAP_AVERAGE_BLOCKS,
                           block_periods=MAP_BLOCK_PERIODS)
    # Known: the steady state or the long-run average. An orbit over which force_gradient * xi
    # reaches -1 lies where the force law reverses the force: outside what the model describes
    # (e.g. metres of core travel at a parametric resonance), as is a motion that diverges.
    # Such points are kept as unknown, never chosen.
    converged = np.asarray(result.usable, dtype=bool).reshape(-1)
    outside = result.reason == 'force_reversal'
    averaged = int(np.count_nonzero(result.status == 'averaged'))
    diverged = int(np.count_nonzero(result.reason == 'diverged'))
    beyond = int(np.count_nonzero(result.reason == 'excursion'))
    velocity = np.asarray(result.velocity, dtype=np.float64).reshape(-1)
    arrays = {
        'period_steps': period_steps,
        'on_steps': on_steps,
        'period': period,
        'duty': duty,
        'velocity': np.where(converged, velocity, np.nan),
        'converged': converged,
        'periods_to_converge': np.asarray(result.periods, dtype=np.int64).reshape(-1),
        'residual': np.asarray(result.residual, dtype=np.float64).reshape(-1),
        'energy_per_metre': _energy_per_metre(
            np.asarray(result.solenoid_work, dtype=np.float64).reshape(-1),
            np.asarray(result.distance, dtype=np.float64).reshape(-1), converged),
    }
    source = {'kind': SOURCE_MODEL, 'engine': 'closed form' if params.closed_form else 'integrator'}
    if params.force_gradient != 0.0:
        source['outside_force_law'] = int(np.count_nonzero(outside))
    # Recorded where they occur: points whose V is a long-run average, and unknown ones by reason.
    for name, count in (('averaged', averaged), ('diverged', diverged), ('beyond_excursion_limit', beyond)):
        if count:
            source[name] = count
    return VelocityMap(grid=grid, params=params, amplitude=amplitude, arrays=arrays,
                       code_version=code_version(), created=_now(), source=source)


def build_measured(points, grid: MapGrid | None = None, *, amplitude: float | None = None,
                   sources: Sequence[str] = ()) -> VelocityMap:
    """A map interpolated from measured average velocities (capsubot_sim.identify.MeasuredPoints).

    The points at one on-voltage (`amplitude`, V; by default the one all the
    points share) give V at the grid points by linear interpolation: over
    the triangles between the points (in period scaled to the grid's span,
    and duty) when they cover an area, along the sweep when they lie on one
    period (a duty sweep) or one duty (a period sweep: the grid points
    nearest that duty at each period). Grid points outside are unknown
    (`converged` False) and never chosen. Repeated points are averaged
    (weighted by 1/uncertainty^2 where all have one). sources: what the
    points came from, recorded in the file. ValueError for unusable points.
    """
    grid = MapGrid() if grid is None else grid
    amplitudes = np.unique(np.round(points.amplitude, 9))
    if amplitude is None:
        if amplitudes.size != 1:
            raise ValueError(f'the points are at several on-voltages ({", ".join(f"{a:g}" for a in amplitudes)} V): '
                             'a map is for one; choose it with amplitude (--amplitude)')
        amplitude = float(amplitudes[0])
    amplitude = _check_amplitude(amplitude)
    chosen = np.flatnonzero(np.isclose(points.amplitude, amplitude, rtol=1e-9, atol=0.0))
    if chosen.size == 0:
        raise ValueError(f'no points at {amplitude:g} V (the points are at '
                         f'{", ".join(f"{a:g}" for a in amplitudes)} V)')
    period, duty, velocity = _average_repeats(points, chosen)
    if period.size < 2:
        raise ValueError('a measured map needs at least 2 distinct points (T, tau)')
    period_steps, on_steps = grid.points()
    grid_period = period_steps * grid.step
    grid_duty = on_steps / period_steps
    span = max(grid.period_max - grid.period_min, grid.step)
    estimate, method = _interpolate(period / span, duty, velocity, grid_period / span, grid_duty,
                                    period_steps, grid, period, duty)
    known = np.isfinite(estimate)
    if not known.any():
        raise ValueError('the measured points cover no point of the map grid '
                         f'(periods {grid.period_min:g}..{grid.period_max:g} s on the {grid.step:g} s step)')
    moving = known & (estimate != 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        cost = np.where(moving, grid_duty / np.abs(np.where(moving, estimate, 1.0)), np.inf)
    arrays = {
        'period_steps': period_steps,
        'on_steps': on_steps,
        'period': grid_period,
        'duty': grid_duty,
        'velocity': estimate,
        'converged': known,
        'periods_to_converge': np.zeros(grid.size, dtype=np.int64),
        'residual': np.zeros(grid.size),
        'energy_per_metre': np.where(known, cost, np.nan),
    }
    source = {'kind': SOURCE_MEASURED, 'from': [str(name) for name in sources], 'points': int(period.size),
              'interpolation': method, 'cost': 'on-time per metre (s/m), duty / |V|'}
    return VelocityMap(grid=grid, params=None, amplitude=amplitude, arrays=arrays, code_version=code_version(),
                       created=_now(), source=source)


def _average_repeats(points, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(period, duty, V) of the distinct points, repeats averaged (1/sigma^2 weights if all have sigma)."""
    keys = np.column_stack([np.round(points.period[chosen], 12), np.round(points.duty[chosen], 12)])
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sigma = points.uncertainty[chosen]
    weights = 1.0 / sigma ** 2 if np.all(np.isfinite(sigma)) else np.ones(chosen.size)
    total = np.bincount(inverse, weights=weights)
    velocity = np.bincount(inverse, weights=weights * points.velocity[chosen]) / total
    return unique[:, 0], unique[:, 1], velocity


def _interpolate(x, y, values, grid_x, grid_y, period_steps, grid: MapGrid, period, duty):
    """Linear interpolation of values at (x, y) onto the grid points; NaN outside. Returns (V, method)."""
    if np.ptp(x) <= 1e-12 and np.ptp(y) > 0:  # one period: a duty sweep
        on_period = np.isclose(grid_x, x[0], rtol=0.0, atol=1e-3 * grid.step / max(
            grid.period_max - grid.period_min, grid.step))  # the sweep's period, if it is on the grid
        order = np.argsort(y)
        inside = on_period & (grid_y >= y[order[0]] - 1e-12) & (grid_y <= y[order[-1]] + 1e-12)
        estimate = np.full(grid_x.size, np.nan)
        estimate[inside] = np.interp(grid_y[inside], y[order], values[order])
        return estimate, f'linear in duty along the sweep at T = {period[0]:.6g} s'
    if np.ptp(y) <= 1e-12 and np.ptp(x) > 0:  # one duty: a period sweep
        nearest = np.abs(grid_y - y[0]) <= 0.5 / period_steps + 1e-12
        order = np.argsort(x)
        inside = nearest & (grid_x >= x[order[0]] - 1e-12) & (grid_x <= x[order[-1]] + 1e-12)
        estimate = np.full(grid_x.size, np.nan)
        estimate[inside] = np.interp(grid_x[inside], x[order], values[order])
        return estimate, (f'linear in period along the sweep at duty {duty[0]:.6g} (the nearest whole '
                          'on-step at each period)')
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import QhullError

    try:
        interpolator = LinearNDInterpolator(np.column_stack([x, y]), values, fill_value=np.nan)
    except (QhullError, ValueError):
        raise ValueError('the measured points lie on a line that is neither one period nor one duty; '
                         'add points off it') from None
    return (np.asarray(interpolator(np.column_stack([grid_x, grid_y])), dtype=np.float64),
            'linear over the triangles between the points (Delaunay, period scaled to the grid span)')


def _read_header(archive: zipfile.ZipFile, path) -> dict:
    try:
        header = json.loads(archive.read(HEADER_MEMBER).decode('utf-8'))
    except KeyError:
        raise MapFileError(f'{path}: not a velocity map ({HEADER_MEMBER} missing)') from None
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise MapFileError(f'{path}: {HEADER_MEMBER} is not valid JSON: {error}') from None
    if not isinstance(header, dict):
        raise MapFileError(f'{path}: {HEADER_MEMBER} is not a JSON object')
    if header.get('format') != FORMAT_NAME:
        raise MapFileError(f'{path}: format is {header.get("format")!r}, expected {FORMAT_NAME!r}')
    version = header.get('format_version')
    if version not in READABLE_VERSIONS:
        raise MapFileError(f'{path}: format version {version!r}; this code reads versions '
                           f'{", ".join(map(str, READABLE_VERSIONS))} (rebuild with `capsubot map build`)')
    required = [('grid', dict), ('amplitude', (int, float)), ('code_version', str), ('created', str)]
    if version == 1:
        required += [('model_params', dict), ('nominal_voltage', (int, float))]
    else:
        required += [('source', dict)]
    for key, kind in required:
        if not isinstance(header.get(key), kind) or isinstance(header.get(key), bool):
            raise MapFileError(f'{path}: header field {key!r} missing or of the wrong type')
    if version == 2 and not (header.get('model_params') is None or isinstance(header['model_params'], dict)):
        raise MapFileError(f'{path}: header field \'model_params\' must be an object or null')
    return header


def _header_params(header: dict, path):
    """ModelParams of a model map's header (None for a measured map); MapFileError when invalid."""
    from capsubot_sim.model import ModelParams
    from capsubot_sim.model.params import FIELDS, TABLE1_FIELDS

    if header['format_version'] == 1:  # the ideal model; the nominal voltage stood beside it
        expected, values = set(TABLE1_FIELDS), dict(header['model_params'])
        if set(values) == expected:
            values['nominal_voltage'] = header['nominal_voltage']
    else:
        if header['model_params'] is None:
            if header['source'].get('kind') != SOURCE_MEASURED:
                raise MapFileError(f'{path}: model_params missing from a map of kind '
                                   f'{header["source"].get("kind")!r}')
            return None
        expected, values = set(FIELDS), dict(header['model_params'])
    if set(header['model_params']) != expected:
        raise MapFileError(f'{path}: model_params must have exactly the fields '
                           f'{sorted(expected)}, got {sorted(header["model_params"])}')
    try:
        return ModelParams.from_dict(values)
    except (TypeError, ValueError, KeyError) as error:
        raise MapFileError(f'{path}: model_params invalid: {error}') from None


def _differences(expected: Mapping[str, float], actual: Mapping[str, float]) -> list[str]:
    names = sorted(set(expected) | set(actual))
    return [f'{name}: file {actual.get(name)!r}, expected {expected.get(name)!r}'
            for name in names
            if not (isinstance(actual.get(name), (int, float))
                    and isinstance(expected.get(name), (int, float))
                    and math.isclose(actual[name], expected[name], rel_tol=_RELATIVE_TOLERANCE))]


def load(path: os.PathLike | str, *, expected_params=None, expected_amplitude: float | None = None,
         expected_grid: MapGrid | None = None) -> VelocityMap:
    """Read and check a map file; MapFileError when it is malformed or not what is expected.

    expected_params (ModelParams), expected_amplitude (V) and expected_grid:
    when given, the file must have been built for them. A measured map has
    no model: expected_params does not apply to it (see VelocityMap.measured).
    """
    path = pathlib.Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise MapFileError(f'{path}: no such map file') from None
    except (zipfile.BadZipFile, OSError) as error:
        raise MapFileError(f'{path}: not a velocity map file ({error})') from None
    with archive:
        header = _read_header(archive, path)
        params = _header_params(header, path)
        try:
            grid_fields = {key: header['grid'][key] for key in ('period_min', 'period_max', 'step')}
            grid = MapGrid(**grid_fields)
        except (KeyError, TypeError, ValueError) as error:
            raise MapFileError(f'{path}: grid invalid: {error}') from None
        arrays = {}
        for name in ARRAYS:
            try:
                with archive.open(name + '.npy') as member:
                    arrays[name] = np.lib.format.read_array(io.BytesIO(member.read()),
                                                            allow_pickle=False)
            except KeyError:
                raise MapFileError(f'{path}: array {name!r} missing') from None
            except (ValueError, OSError, zipfile.BadZipFile, EOFError) as error:
                raise MapFileError(f'{path}: array {name!r} unreadable: {error}') from None
    problems = []
    if expected_params is not None and params is not None:
        problems += [f'model parameter {text}'
                     for text in _differences(expected_params.as_dict(), params.as_dict())]
    if expected_amplitude is not None and not math.isclose(header['amplitude'], expected_amplitude,
                                                           rel_tol=_RELATIVE_TOLERANCE):
        problems.append(f'amplitude: file {header["amplitude"]!r} V, expected {expected_amplitude!r} V')
    if expected_grid is not None:
        problems += [f'grid {text}' for text in _differences(expected_grid.as_dict(),
                                                             grid.as_dict())]
    if problems:
        raise MapFileError(f'{path}: built for other parameters than expected: '
                           + '; '.join(problems))
    source = header.get('source', {'kind': SOURCE_MODEL})
    try:
        return VelocityMap(grid=grid, params=params, amplitude=float(header['amplitude']), arrays=arrays,
                           code_version=header['code_version'], created=header['created'], source=source)
    except MapFileError as error:
        raise MapFileError(f'{path}: {error}') from None
    except ValueError as error:
        raise MapFileError(f'{path}: {error}') from None


def default_cache_dir() -> pathlib.Path:
    """Where default maps are cached: the project's cache directory (capsubot_sim.cache)."""
    from capsubot_sim.cache import cache_dir
    return cache_dir()


def _model_source_digest() -> str:
    """Digest of the model's source, so a cached map is rebuilt when the physics code changes."""
    import capsubot_sim.model as model

    digest = hashlib.sha256()
    for source in sorted(pathlib.Path(model.__file__).parent.glob('*.py')):
        digest.update(source.name.encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()


def cached_map_path(params, grid: MapGrid, amplitude: float,
                    cache_dir: os.PathLike | str | None = None) -> pathlib.Path:
    """The cache file for these inputs (params, grid, amplitude, model source, format version)."""
    key = json.dumps({'format_version': FORMAT_VERSION, 'params': params.as_dict(),
                      'grid': grid.as_dict(), 'amplitude': amplitude,
                      'model': _model_source_digest()},
                     sort_keys=True)
    name = 'velocity_map_' + hashlib.sha256(key.encode()).hexdigest()[:16] + '.npz'
    return pathlib.Path(cache_dir or default_cache_dir()) / 'maps' / name


def load_or_build_cached(params=None, grid: MapGrid | None = None, *,
                         amplitude: float = DEFAULT_AMPLITUDE, jobs: int = 1,
                         cache_dir: os.PathLike | str | None = None,
                         log: Callable[[str], None] | None = None,
                         progress: Callable[[int], None] | None = None
                         ) -> tuple[VelocityMap, pathlib.Path]:
    """The map for these inputs from the cache, built and cached first when absent or unreadable.

    log(text) is told what happens; progress(points_done) is called while building.
    """
    from capsubot_sim.model import ModelParams

    params = ModelParams() if params is None else params
    grid = MapGrid() if grid is None else grid
    path = cached_map_path(params, grid, amplitude, cache_dir)
    if path.exists():
        try:
            return load(path, expected_params=params, expected_amplitude=amplitude, expected_grid=grid), path
        except MapFileError as error:
            if log:
                log(f'cached map unusable, rebuilding: {error}')
    if log:
        engine = 'exact model' if params.closed_form else 'integrator: up to a minute on 2 cores'
        log(f'building the velocity map ({grid.size} points, {jobs} job(s), {engine}) into {path}')
    velocity_map = build(params, grid, amplitude=amplitude, jobs=jobs, progress=progress)
    velocity_map.save(path)
    return velocity_map, path
