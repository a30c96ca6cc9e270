"""Lookup map of the steady-state velocity V(T, tau): build, save, load.

The map covers exactly the commands the supply can produce (paper sect. 6.1:
a voltage list on a fixed time step, 1 ms by default): every period of a whole
number n of steps in [period_min, period_max] and, for each, every whole
number of on-steps k = 1..n-1, i.e. duty k/n. For each point it holds the
steady-state average velocity V (m/s, paper eq. 6) from the exact model
(`capsubot_sim.model.steady_state_grid`), whether the periodic orbit was found
(unconverged points are kept for inspection but never chosen), how many
periods it took, and the energy per metre travelled (J/m: solenoid work per
period over |distance per period|), the cost that breaks ties between points
of equal V.

File format (`FORMAT_NAME`, version `FORMAT_VERSION`): one zip archive, the
layout of numpy's .npz, with a UTF-8 JSON member `header.json` (format name
and version, grid, model parameters, amplitude, nominal voltage, code version,
creation time, units) and one .npy member per per-point array. Why: a single
self-describing file, arrays stored exactly (float64, no text round trip) and
compressed, no pickle anywhere (loading cannot execute code), and readable
without this package: `numpy.load(path)['velocity']`, and the header with any
zip tool (`unzip -p map.npz header.json`).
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
from typing import Callable, Mapping

import numpy as np

from capsubot_controller.defaults import (DEFAULT_AMPLITUDE, DEFAULT_NOMINAL_VOLTAGE,
                                          DEFAULT_PERIOD_MAX, DEFAULT_PERIOD_MIN, DEFAULT_STEP)

FORMAT_NAME = 'capsubot.velocity_map'
FORMAT_VERSION = 1
HEADER_MEMBER = 'header.json'

#: Per-point arrays stored in the file: name -> (numpy dtype kind, unit).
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
    """V(T, tau) over a `MapGrid` for one robot (`params`) at one supply amplitude.

    Arrays are per point (see `ARRAYS`); `period` in s, `velocity` in m/s,
    `energy_per_metre` in J/m (inf where the point does not move, NaN where it
    did not converge). They are checked against the grid and made read-only.
    """

    grid: MapGrid
    params: object  # capsubot_sim.model.ModelParams
    amplitude: float        # V, the supply's on-voltage U0
    nominal_voltage: float  # V at which the force is params.F0
    arrays: Mapping[str, np.ndarray]
    code_version: str
    created: str  # ISO 8601, UTC

    def __post_init__(self) -> None:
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
    def force(self) -> float:
        """Solenoid force while on (N): F0 * amplitude / nominal_voltage."""
        return self.params.F0 * self.amplitude / self.nominal_voltage

    def header(self) -> dict:
        """The JSON header written to the file."""
        return {
            'format': FORMAT_NAME,
            'format_version': FORMAT_VERSION,
            'created': self.created,
            'code_version': self.code_version,
            'model_params': self.params.as_dict(),
            'amplitude': self.amplitude,
            'nominal_voltage': self.nominal_voltage,
            'force': self.force,
            'grid': {**self.grid.as_dict(), 'points': len(self)},
            'arrays': {name: {'unit': unit, 'dtype': str(self.arrays[name].dtype),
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


def build(params=None, grid: MapGrid | None = None, *, amplitude: float = DEFAULT_AMPLITUDE,
          nominal_voltage: float = DEFAULT_NOMINAL_VOLTAGE, jobs: int = 1,
          progress: Callable[[int], None] | None = None) -> VelocityMap:
    """Compute the map with the exact model.

    params: capsubot_sim.model.ModelParams (Table 1 defaults when None);
    amplitude, nominal_voltage: V, the force is F0 * amplitude / nominal_voltage;
    jobs: worker processes for the model; progress: called with the number of
    points done so far.
    """
    from capsubot_sim.model import ModelParams, steady_state_grid

    params = ModelParams() if params is None else params
    grid = MapGrid() if grid is None else grid
    for name, value in (('amplitude', amplitude), ('nominal_voltage', nominal_voltage)):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f'{name} must be a finite number > 0 V, got {value!r}')
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f'jobs must be an integer >= 1, got {jobs!r}')
    force = params.F0 * amplitude / nominal_voltage
    period_steps, on_steps = grid.points()
    period = period_steps * grid.step
    duty = on_steps / period_steps
    result = steady_state_grid(params, period, duty, force, jobs=jobs, progress=progress)
    converged = np.asarray(result.converged, dtype=bool).reshape(-1)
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
    return VelocityMap(grid=grid, params=params, amplitude=float(amplitude),
                       nominal_voltage=float(nominal_voltage), arrays=arrays,
                       code_version=code_version(),
                       created=datetime.datetime.now(datetime.timezone.utc).isoformat(
                           timespec='seconds'))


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
    if header.get('format_version') != FORMAT_VERSION:
        raise MapFileError(f'{path}: format version {header.get("format_version")!r}; this code '
                           f'reads version {FORMAT_VERSION} only '
                           '(rebuild with `capsubot map build`)')
    for key, kind in (('grid', dict), ('model_params', dict), ('amplitude', (int, float)),
                      ('nominal_voltage', (int, float)), ('code_version', str), ('created', str)):
        if not isinstance(header.get(key), kind) or isinstance(header.get(key), bool):
            raise MapFileError(f'{path}: header field {key!r} missing or of the wrong type')
    return header


def _differences(expected: Mapping[str, float], actual: Mapping[str, float]) -> list[str]:
    names = sorted(set(expected) | set(actual))
    return [f'{name}: file {actual.get(name)!r}, expected {expected.get(name)!r}'
            for name in names
            if not (isinstance(actual.get(name), (int, float))
                    and isinstance(expected.get(name), (int, float))
                    and math.isclose(actual[name], expected[name], rel_tol=_RELATIVE_TOLERANCE))]


def load(path: os.PathLike | str, *, expected_params=None, expected_amplitude: float | None = None,
         expected_nominal_voltage: float | None = None,
         expected_grid: MapGrid | None = None) -> VelocityMap:
    """Read and check a map file; MapFileError when it is malformed or not what is expected.

    expected_params (ModelParams), expected_amplitude / expected_nominal_voltage
    (V) and expected_grid: when given, the file must have been built for them.
    """
    from capsubot_sim.model import ModelParams

    path = pathlib.Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise MapFileError(f'{path}: no such map file') from None
    except (zipfile.BadZipFile, OSError) as error:
        raise MapFileError(f'{path}: not a velocity map file ({error})') from None
    with archive:
        header = _read_header(archive, path)
        known = set(ModelParams().as_dict())
        if set(header['model_params']) != known:
            raise MapFileError(f'{path}: model_params must have exactly the fields '
                               f'{sorted(known)}, got {sorted(header["model_params"])}')
        try:
            params = ModelParams.from_dict(header['model_params'])
        except (TypeError, ValueError, KeyError) as error:
            raise MapFileError(f'{path}: model_params invalid: {error}') from None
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
    if expected_params is not None:
        problems += [f'model parameter {text}'
                     for text in _differences(expected_params.as_dict(), params.as_dict())]
    for name, expected in (('amplitude', expected_amplitude),
                           ('nominal_voltage', expected_nominal_voltage)):
        if expected is not None and not math.isclose(header[name], expected,
                                                     rel_tol=_RELATIVE_TOLERANCE):
            problems.append(f'{name}: file {header[name]!r} V, expected {expected!r} V')
    if expected_grid is not None:
        problems += [f'grid {text}' for text in _differences(expected_grid.as_dict(),
                                                             grid.as_dict())]
    if problems:
        raise MapFileError(f'{path}: built for other parameters than expected: '
                           + '; '.join(problems))
    try:
        return VelocityMap(grid=grid, params=params, amplitude=float(header['amplitude']),
                           nominal_voltage=float(header['nominal_voltage']), arrays=arrays,
                           code_version=header['code_version'], created=header['created'])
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


def cached_map_path(params, grid: MapGrid, amplitude: float, nominal_voltage: float,
                    cache_dir: os.PathLike | str | None = None) -> pathlib.Path:
    """The cache file for these inputs (params, grid, amplitude, model source, format version)."""
    key = json.dumps({'format_version': FORMAT_VERSION, 'params': params.as_dict(),
                      'grid': grid.as_dict(), 'amplitude': amplitude,
                      'nominal_voltage': nominal_voltage, 'model': _model_source_digest()},
                     sort_keys=True)
    name = 'velocity_map_' + hashlib.sha256(key.encode()).hexdigest()[:16] + '.npz'
    return pathlib.Path(cache_dir or default_cache_dir()) / 'maps' / name


def load_or_build_cached(params=None, grid: MapGrid | None = None, *,
                         amplitude: float = DEFAULT_AMPLITUDE,
                         nominal_voltage: float = DEFAULT_NOMINAL_VOLTAGE, jobs: int = 1,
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
    path = cached_map_path(params, grid, amplitude, nominal_voltage, cache_dir)
    if path.exists():
        try:
            return load(path, expected_params=params, expected_amplitude=amplitude,
                        expected_nominal_voltage=nominal_voltage, expected_grid=grid), path
        except MapFileError as error:
            if log:
                log(f'cached map unusable, rebuilding: {error}')
    if log:
        log(f'building the velocity map ({grid.size} points, {jobs} job(s)) into {path}')
    velocity_map = build(params, grid, amplitude=amplitude, nominal_voltage=nominal_voltage,
                         jobs=jobs, progress=progress)
    velocity_map.save(path)
    return velocity_map, path
