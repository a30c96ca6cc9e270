"""Steady-state (periodic) motion under a periodic supply voltage (or solenoid force) and its average velocity.

The steady state is the fixed point of the Poincare map P on (x_dot, xi,
xi_dot) at period boundaries (x drops out). It is found by Newton's method on
P(s) - s with a finite-difference Jacobian; when Newton fails, the map is
iterated plainly (as the motion itself evolves) for growing stretches with
Newton retried after each; the result is verified by one more period from
the returned orbit.

Tolerance: in scaled units s = (x_dot / v_ref, xi / xi_ref, xi_dot / v_ref),
with xi_ref = F/c, v_ref = F omega / c and F the force amplitude (N when it
is zero), `tol` bounds the residual max|P(s) - s| at the returned orbit. The
error of the orbit itself is about residual / (1 - multiplier), multiplier
being the spectral radius of the map's Jacobian (reported). Within about
1e-6 relative of a resonance (omega T a multiple of 2 pi without sticking)
the orbit's size diverges and no steady state converges: the result then
says so (converged False).

The drive: `amplitude` is the on-voltage U0 (V; default the model's
nominal voltage, i.e. the force F0; negative reverses the current); for
closed-form models the force itself can be given instead (`force`, N, >= 0). With coil lag the current starts
on its own periodic orbit (the coil equation is linear and does not depend
on the mechanics) and the Poincare map stays one on (x_dot, xi, xi_dot).
The integrator's results carry its error (below 1e-6 relative at the
default 60 steps per natural period, see model._kernel) on top of `tol`.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import multiprocessing
import sys
import threading
from collections.abc import Callable, Sequence

import numpy as np

from capsubot_sim.model import _kernel
from capsubot_sim.model.dynamics import CapsuleState, _as_pieces
from capsubot_sim.model.params import ModelParams

DEFAULT_TOL = 1e-10
DEFAULT_MAX_PERIODS = 3000
# Plain periods from rest before Newton starts (lets the stick/slip pattern form).
COLD_START_PERIODS = 3
# Longest PWM period, in natural periods 2 pi / omega of the model: the cost of a steady
# state grows with it (seconds at this limit with the integrator), and V tends to the
# quasi-static limit long before.
MAX_NATURAL_PERIODS = 1000

METHOD_NAMES = {
    _kernel.METHOD_NONE: 'none',
    _kernel.METHOD_NEWTON: 'newton',
    _kernel.METHOD_ITERATION: 'iteration',
    _kernel.METHOD_PERIOD2: 'period-2',
}


@dataclasses.dataclass(frozen=True)
class SteadyState:
    """Steady periodic motion and its per-period figures (SI).

    velocity: average housing velocity V over one period, eq. (6) (m/s);
    velocity_dimensionless: V c / (F omega) with F the force amplitude (at the
    steady current of the on-voltage, xi = 0);
    converged: the residual of the Poincare map at `orbit` is <= the tolerance
    (see the module docstring), verified by simulating one more period;
    method: 'newton' or 'iteration' when converged; 'period-2' when the motion
    settles on a cycle of two periods (not a T-periodic steady state: velocity
    and per-period figures are then means over the two periods); 'none' when
    nothing converged within max_periods (velocity is then that of the last
    period of plain iteration from rest and is NOT a steady-state value; NaN,
    with the orbit at rest, where the motion grew without bound, e.g. at a
    resonance that a force gradient excites parametrically);
    periods: periods simulated in all (map evaluations, Jacobians included);
    residual: of the Poincare map at the orbit (dimensionless, see above);
    multiplier: spectral radius of the map's Jacobian at the orbit (< 1:
    stable; 1 for orbits on which the housing never moves, stuck_time ==
    period, where the free core swing is neutral; NaN where not computed);
    orbit: state at the period boundary (x = 0), when the force switches on
    (its current: the coil current there with coil lag, else 0);
    period: T (s); distance: housing travel per period (m); on_time: time per
    period with nonzero force (s); stuck_time: time per period the housing
    sticks (s); friction_work: N * integral |x_dot| dt per period (J);
    solenoid_work: integral Fe xi_dot dt per period (J); max_core_excursion:
    the largest |xi| over the period (m; NaN for the exact engine, whose
    force does not depend on xi): where force_gradient * xi reaches -1 the
    force law reverses the force, and the orbit lies outside what it models.
    """

    velocity: float
    velocity_dimensionless: float
    converged: bool
    method: str
    periods: int
    residual: float
    multiplier: float
    orbit: CapsuleState
    period: float
    distance: float
    on_time: float
    stuck_time: float
    friction_work: float
    solenoid_work: float
    max_core_excursion: float


@dataclasses.dataclass(frozen=True)
class GridResult:
    """Steady states of many PWM points; arrays align with the input `period` and `duty`.

    Fields as in SteadyState (velocity m/s, distance m, works J, times s);
    method holds the names of SteadyState.method; orbit: (x_dot m/s, xi m,
    xi_dot m/s) at the period boundary per point (n x 3).
    """

    period: np.ndarray
    duty: np.ndarray
    velocity: np.ndarray
    velocity_dimensionless: np.ndarray
    converged: np.ndarray
    method: np.ndarray
    periods: np.ndarray
    residual: np.ndarray
    multiplier: np.ndarray
    distance: np.ndarray
    on_time: np.ndarray
    stuck_time: np.ndarray
    friction_work: np.ndarray
    solenoid_work: np.ndarray
    max_core_excursion: np.ndarray
    orbit: np.ndarray

    def __len__(self) -> int:
        return len(self.period)


def max_period(params: ModelParams) -> float:
    """Longest period (s) a steady state is computed for: MAX_NATURAL_PERIODS natural periods."""
    return MAX_NATURAL_PERIODS * params.natural_period


def _period_range_text(params: ModelParams) -> str:
    return (f'(0, {max_period(params):.6g}] s ({MAX_NATURAL_PERIODS} natural periods 2 pi / omega = '
            f'{params.natural_period * 1e3:.4g} ms of this model)')


def _check_period(period: float, params: ModelParams) -> float:
    if isinstance(period, bool) or not isinstance(period, (int, float, np.floating, np.integer)):
        raise ValueError(f'period must be a number of seconds, got {period!r}')
    period = float(period)
    if not (math.isfinite(period) and 0.0 < period <= max_period(params)):
        raise ValueError(f'period must lie in {_period_range_text(params)}, got {period!r}')
    return period


def _check_duty(duty: float) -> float:
    if isinstance(duty, bool) or not isinstance(duty, (int, float, np.floating, np.integer)):
        raise ValueError(f'duty must be a number in (0, 1), got {duty!r}')
    duty = float(duty)
    if not (0.0 < duty < 1.0):
        raise ValueError(f'duty must lie in the open interval (0, 1), got {duty!r}')
    return duty


def _drive(params: ModelParams, force: float | None, amplitude: float | None) -> tuple[float, float]:
    """(kernel amplitude, |force amplitude| N): the force for the closed form, else the drive u = U0 / U_nominal."""
    if force is not None and amplitude is not None:
        raise ValueError('give the on-voltage (amplitude, V) or the force (N), not both')
    if force is not None:
        if isinstance(force, bool) or not isinstance(force, (int, float, np.floating, np.integer)):
            raise ValueError(f'force must be a number of newtons, got {force!r}')
        force = float(force)
        if not (math.isfinite(force) and force >= 0.0):
            raise ValueError(f'force must be finite and >= 0 N, got {force!r}')
        if not params.closed_form:
            raise ValueError('force: this model\'s force depends on the coil current and the core position '
                             '(coil_time_constant or force_gradient set); give the on-voltage (amplitude, V)')
        return force, force
    if amplitude is None:
        if params.closed_form:
            return params.F0, params.F0
        amplitude = params.nominal_voltage
    if isinstance(amplitude, bool) or not isinstance(amplitude, (int, float, np.floating, np.integer)):
        raise ValueError(f'amplitude must be a number of volts, got {amplitude!r}')
    amplitude = float(amplitude)
    if not math.isfinite(amplitude):
        raise ValueError(f'amplitude must be a finite voltage (V), got {amplitude!r}')
    force = params.force_at_voltage(amplitude)
    if params.closed_form:
        return force, abs(force)
    return amplitude / params.nominal_voltage, abs(force)


def _check_solver(tol: float, max_periods: int) -> tuple[float, int]:
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0.0):
        raise ValueError(f'tol must be finite and > 0, got {tol!r}')
    if isinstance(max_periods, bool) or not isinstance(max_periods, (int, np.integer)) or max_periods < 1:
        raise ValueError(f'max_periods must be an integer >= 1, got {max_periods!r}')
    return float(tol), int(max_periods)


def _check_friction(params: ModelParams) -> None:
    if not params.N > 0.0:
        raise ValueError('a steady state needs friction: mu must be > 0 (without it the average velocity '
                         'is whatever the initial momentum was)')


def _scales(params: ModelParams, amplitude: float) -> np.ndarray:
    """Scales of (x_dot, xi, xi_dot) from the force amplitude (N)."""
    ref = amplitude if amplitude > 0.0 else params.N
    v_ref = ref * params.omega / params.c
    return np.array([v_ref, ref / params.c, v_ref])


def _dimensionless(params: ModelParams, velocity, amplitude: float):
    if amplitude == 0.0:
        return velocity * 0.0
    return velocity * params.c / (amplitude * params.omega)


def _constants(params: ModelParams, steps_per_period: float | None) -> np.ndarray:
    if steps_per_period is None or params.closed_form:
        return params.kernel_constants
    return params.integrator_constants(steps_per_period)


def _solve(params: ModelParams, pieces: np.ndarray, durations: np.ndarray, force_amplitude: float,
           tol: float, max_periods: int, steps_per_period: float | None = None) -> SteadyState:
    """Steady state of one period of pieces: forces (N) for closed-form models, else drives u."""
    _check_friction(params)
    constants = _constants(params, steps_per_period)
    period = float(durations.sum())
    scales = _scales(params, force_amplitude)
    orbit = np.empty(3)
    acc = np.empty(_kernel.N_ACC)
    velocity, residual, method, periods, multiplier = _kernel.steady_orbit(
        constants, pieces, durations, period, scales, np.zeros(3), COLD_START_PERIODS,
        tol, max_periods, orbit, acc)
    v, xi, w = orbit * scales
    if not (np.all(np.isfinite(orbit)) and math.isfinite(velocity)):  # grew without bound: no orbit
        v = xi = w = 0.0
        velocity = math.nan
    if params.closed_form:
        current = 0.0  # follows the voltage; not part of the state
        slip = _kernel.select_mode(constants, float(v), float(xi), float(w), float(pieces[0]))
    else:
        current = float(_kernel.periodic_current(constants, pieces, durations))
        slip = _kernel.select_mode_integrator(constants, float(pieces[0]), current, 0.0, float(v), float(xi), float(w))
    return SteadyState(
        velocity=float(velocity),
        velocity_dimensionless=float(_dimensionless(params, velocity, force_amplitude)),
        converged=method in (_kernel.METHOD_NEWTON, _kernel.METHOD_ITERATION),
        method=METHOD_NAMES[int(method)],
        periods=int(periods),
        residual=float(residual),
        multiplier=float(multiplier),
        orbit=CapsuleState(x=0.0, x_dot=float(v), xi=float(xi), xi_dot=float(w), slip=int(slip),
                           current=current),
        period=period,
        distance=float(acc[_kernel.ACC_DISTANCE]),
        on_time=float(acc[_kernel.ACC_ON_TIME]),
        stuck_time=float(acc[_kernel.ACC_STUCK_TIME]),
        friction_work=float(acc[_kernel.ACC_FRICTION_WORK]),
        solenoid_work=float(acc[_kernel.ACC_SOLENOID_WORK]),
        max_core_excursion=math.nan if params.closed_form else float(acc[_kernel.ACC_MAX_XI]),
    )


def steady_state(params: ModelParams, period: float, duty: float, force: float | None = None, *,
                 amplitude: float | None = None, tol: float = DEFAULT_TOL,
                 max_periods: int = DEFAULT_MAX_PERIODS,
                 steps_per_period: float | None = None) -> SteadyState:
    """Steady state under PWM, eq. (4)/(14): on-voltage `amplitude` (V) during duty*period of each period (s).

    amplitude defaults to the nominal voltage (force F0); closed-form models
    may be given the force while on instead (`force`, N). Starts from rest;
    tol and the result are described in SteadyState and the module
    docstring; max_periods bounds the periods simulated in the search (the
    Jacobian for `multiplier` and the verifying period come on top);
    steps_per_period: the integrator's accuracy (models with coil lag or a
    force gradient; default 60). Raises ValueError naming an invalid argument.
    """
    period = _check_period(period, params)
    duty = _check_duty(duty)
    drive, force_amplitude = _drive(params, force, amplitude)
    tol, max_periods = _check_solver(tol, max_periods)
    on = duty * period
    return _solve(params, np.array([drive, 0.0]), np.array([on, period - on]), force_amplitude, tol,
                  max_periods, steps_per_period)


def steady_state_piecewise(params: ModelParams, forces: Sequence[float], durations: Sequence[float], *,
                           tol: float = DEFAULT_TOL, max_periods: int = DEFAULT_MAX_PERIODS) -> SteadyState:
    """Steady state under any periodic piecewise-constant force (closed-form models); one period as pieces.

    forces (N) and durations (s, >= 0, positive sum) of the pieces of one
    period; the period boundary is the start of the first piece. The force
    amplitude for the tolerance and the dimensionless velocity is max |force|.
    """
    if not params.closed_form:
        raise ValueError('steady_state_piecewise drives the model by forces; this model\'s force depends on '
                         'the coil current and the core position: use steady_state with amplitude (V)')
    force_array, duration_array = _as_pieces(forces, durations)
    if force_array.size == 0 or not duration_array.sum() > 0.0:
        raise ValueError('durations must have a positive sum (the period, s)')
    tol, max_periods = _check_solver(tol, max_periods)
    amplitude = float(np.max(np.abs(force_array)))
    return _solve(params, force_array, duration_array, amplitude, tol, max_periods)


def pwm_grid(period_min: float = 0.020, period_max: float = 0.200,
             step: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """(periods, duties) of every PWM on a time grid.

    Periods are k*step in [period_min, period_max] (s); for each, the on-time
    takes every whole number of steps from 1 to period/step - 1 (the default
    is the velocity map's grid, 19,729 points).
    """
    for name, value in (('period_min', period_min), ('period_max', period_max), ('step', step)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'{name} must be finite and > 0 s, got {value!r}')
    first = math.ceil(period_min / step - 1e-9)
    last = math.floor(period_max / step + 1e-9)
    if first < 2 or last < first:
        raise ValueError(f'need 2*step <= period_min <= period_max, got {period_min!r}, {period_max!r}, step {step!r}')
    periods = []
    duties = []
    for n_steps in range(first, last + 1):
        on_steps = np.arange(1, n_steps)
        periods.append(np.full(on_steps.size, n_steps * step))
        duties.append(on_steps / n_steps)
    return np.concatenate(periods), np.concatenate(duties)


def _warm_order(periods: np.ndarray, duties: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Processing order (by period, then duty) and, per position, the position to warm-start from."""
    order = np.lexsort((duties, periods))
    p = periods[order]
    d = duties[order]
    warm = np.full(order.size, -1, dtype=np.int64)
    first_of_prev = -1
    prev_period_first_duty = math.nan
    for i in range(order.size):
        if i > 0 and p[i] == p[i - 1]:
            warm[i] = i - 1
            continue
        # First point of a new period: warm-start from the first point of the
        # previous period if periods and duties are close.
        if first_of_prev >= 0 and abs(p[i] - p[first_of_prev]) <= 0.05 * p[i] \
                and abs(d[i] - prev_period_first_duty) <= 0.05:
            warm[i] = first_of_prev
        first_of_prev = i
        prev_period_first_duty = d[i]
    return order, warm


def _grid_chunk(constants: np.ndarray, periods: np.ndarray, duties: np.ndarray, amplitude: float,
                warm: np.ndarray, tol: float, max_periods: int, seeds: np.ndarray | None = None,
                retry_from_rest: bool = True) -> tuple[np.ndarray, ...]:
    """Steady states of a chunk; seeds (n x 3, scaled orbits, NaN rows: none) start points from there.

    A seeded point warm-starts from itself: the kernel reads orbit[i] (the
    seed, marked converged) before it writes point i's own orbit there.
    """
    n = periods.size
    velocity = np.empty(n)
    residual = np.empty(n)
    method = np.zeros(n, dtype=np.int64)
    n_periods = np.zeros(n, dtype=np.int64)
    multiplier = np.empty(n)
    acc = np.empty((n, _kernel.N_ACC))
    orbit = np.empty((n, 3))
    if seeds is not None:
        seeded = np.all(np.isfinite(seeds), axis=1)
        orbit[seeded] = seeds[seeded]
        method[seeded] = _kernel.METHOD_NEWTON
        warm = np.where(seeded, np.arange(n), warm)
    _kernel.steady_grid(constants, periods, duties, amplitude, warm, COLD_START_PERIODS, tol, max_periods,
                        retry_from_rest, velocity, residual, method, n_periods, multiplier, acc, orbit)
    return velocity, residual, method, n_periods, multiplier, acc, orbit


def steady_state_grid(params: ModelParams, periods, duties, force: float | None = None, *,
                      amplitude: float | None = None, tol: float = DEFAULT_TOL,
                      max_periods: int = DEFAULT_MAX_PERIODS, jobs: int = 1,
                      progress: Callable[[int], None] | None = None,
                      steps_per_period: float | None = None,
                      start_orbits: np.ndarray | None = None, retry_from_rest: bool = True) -> GridResult:
    """Steady states of many PWM points (periods in s, duties in (0, 1), same length).

    The drive (amplitude V, or force N for closed-form models) and
    steps_per_period as for steady_state. Points are solved in order of
    period then duty, each starting from a neighbour's orbit (from rest when
    there is none or that fails), or from start_orbits (n x 3: x_dot m/s, xi
    m, xi_dot m/s per point, e.g. GridResult.orbit of a nearby model; NaN
    rows: none) when given. A point whose warm start fails is solved again
    from rest unless retry_from_rest is false (its cost doubles; where the
    motion does not settle near a neighbour's orbit, e.g. around a
    resonance, it rarely settles from rest). jobs > 1 splits the points over
    that many processes. progress(n_done) is called as batches of points finish.
    """
    period_array = np.ascontiguousarray(periods, dtype=np.float64)
    duty_array = np.ascontiguousarray(duties, dtype=np.float64)
    if period_array.ndim != 1 or period_array.shape != duty_array.shape:
        raise ValueError('periods and duties must be 1-D arrays of the same length')
    if not np.all(np.isfinite(period_array) & (period_array > 0.0) & (period_array <= max_period(params))):
        raise ValueError(f'periods must lie in {_period_range_text(params)}')
    if not np.all((duty_array > 0.0) & (duty_array < 1.0)):
        raise ValueError('duties must lie in the open interval (0, 1)')
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValueError(f'jobs must be an integer >= 1, got {jobs!r}')
    drive, force_amplitude = _drive(params, force, amplitude)
    tol, max_periods = _check_solver(tol, max_periods)
    _check_friction(params)
    constants = _constants(params, steps_per_period)
    order, warm = _warm_order(period_array, duty_array)
    n = order.size
    p_sorted = period_array[order]
    d_sorted = duty_array[order]
    scales = _scales(params, force_amplitude)
    seeds = None
    if start_orbits is not None:
        start = np.asarray(start_orbits, dtype=np.float64)
        if start.shape != (n, 3):
            raise ValueError(f'start_orbits must have shape ({n}, 3) (x_dot, xi, xi_dot per point), '
                             f'got {start.shape}')
        seeds = start[order] / scales
    n_chunks = max(1, min(n, 8 * jobs if jobs > 1 else max(1, n // 1000)))
    bounds = np.linspace(0, n, n_chunks + 1).astype(np.int64)
    chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=False) if b > a]

    def chunk_args(a: int, b: int):
        local_warm = warm[a:b] - a
        local_warm[local_warm < 0] = -1
        return (constants, p_sorted[a:b], d_sorted[a:b], drive, local_warm, tol, max_periods,
                None if seeds is None else seeds[a:b], bool(retry_from_rest))

    results: dict[int, tuple[np.ndarray, ...]] = {}
    done = 0
    if jobs == 1 or len(chunks) == 1:
        for a, b in chunks:
            results[a] = _grid_chunk(*chunk_args(a, b))
            done += b - a
            if progress is not None:
                progress(done)
    else:
        # fork is fastest (workers inherit the loaded kernel) but unsafe once
        # other threads run, e.g. in a ROS process with DDS threads: then forkserver.
        threaded = threading.active_count() > 1 or 'rclpy' in sys.modules
        context = multiprocessing.get_context('forkserver' if threaded else 'fork')
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            futures = {pool.submit(_grid_chunk, *chunk_args(a, b)): (a, b) for a, b in chunks}
            for future in concurrent.futures.as_completed(futures):
                a, b = futures[future]
                results[a] = future.result()
                done += b - a
                if progress is not None:
                    progress(done)
    parts = [results[a] for a, _ in chunks]
    velocity, residual, method, n_periods, multiplier, acc, orbit = (
        np.concatenate([part[i] for part in parts]) for i in range(7))
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.arange(n)

    def back(values: np.ndarray) -> np.ndarray:
        return values[inverse]

    method_names = np.array([METHOD_NAMES[code] for code in range(4)], dtype=object)
    velocity = back(velocity)
    method = back(method)
    acc = back(acc)
    return GridResult(
        period=period_array.copy(),
        duty=duty_array.copy(),
        velocity=velocity,
        velocity_dimensionless=_dimensionless(params, velocity, force_amplitude),
        converged=(method == _kernel.METHOD_NEWTON) | (method == _kernel.METHOD_ITERATION),
        method=method_names[method],
        periods=back(n_periods),
        residual=back(residual),
        multiplier=back(multiplier),
        distance=acc[:, _kernel.ACC_DISTANCE].copy(),
        on_time=acc[:, _kernel.ACC_ON_TIME].copy(),
        stuck_time=acc[:, _kernel.ACC_STUCK_TIME].copy(),
        friction_work=acc[:, _kernel.ACC_FRICTION_WORK].copy(),
        solenoid_work=acc[:, _kernel.ACC_SOLENOID_WORK].copy(),
        max_core_excursion=(np.full(n, np.nan) if params.closed_form else acc[:, _kernel.ACC_MAX_XI].copy()),
        orbit=back(orbit) * scales,
    )
