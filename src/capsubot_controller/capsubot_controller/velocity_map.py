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
* measurements (`capsubot_calibration.measured_map.build_measured`): V interpolated linearly between measured
  points (a table or recorded sweeps) where no model fits, known only inside
  what the points cover, and the cost the on-time per metre (s/m: duty /
  |V|; the energy is not measured, and at a fixed on-voltage the coil's
  energy grows with the on-time). Its model_params are null.

The grid is `map_grid.MapGrid`; the file format and its checks are in `map_format`.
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
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from capsubot_controller.defaults import DEFAULT_AMPLITUDE
from capsubot_controller.map_format import (
    ARRAYS,
    COST_UNIT,
    FORMAT_NAME,
    FORMAT_VERSION,
    HEADER_MEMBER,
    SOURCE_MEASURED,
    SOURCE_MODEL,
    MapFileError,
    check_arrays,
    header_params,
    read_header,
)
from capsubot_controller.map_grid import MapGrid

if TYPE_CHECKING:  # the model (numba) is imported only where a map is built or read
    from capsubot_sim.model import ModelParams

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

_RELATIVE_TOLERANCE = 1e-9
#: m per period: below this the housing counts as not moving (energy per metre inf).
STILL_DISTANCE = 1e-12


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
    params: ModelParams | None  # None for a measured map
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
        check_arrays(self.grid, self.arrays)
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


def utc_now() -> str:
    """Now, UTC, ISO 8601 to the second: when a map was created."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')


def check_amplitude(amplitude: float) -> float:
    """The on-voltage of a map (V) as a float; ValueError unless finite and > 0."""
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
    amplitude = check_amplitude(amplitude)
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
    source: dict[str, Any] = {'kind': SOURCE_MODEL, 'engine': 'closed form' if params.closed_form else 'integrator'}
    if params.force_gradient != 0.0:
        source['outside_force_law'] = int(np.count_nonzero(outside))
    # Recorded where they occur: points whose V is a long-run average, and unknown ones by reason.
    for name, count in (('averaged', averaged), ('diverged', diverged), ('beyond_excursion_limit', beyond)):
        if count:
            source[name] = count
    return VelocityMap(grid=grid, params=params, amplitude=amplitude, arrays=arrays,
                       code_version=code_version(), created=utc_now(), source=source)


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
        header = read_header(archive, path)
        params = header_params(header, path)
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
    """Where default maps are cached: the project's cache directory (capsubot_common.cache)."""
    from capsubot_common.cache import cache_dir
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
