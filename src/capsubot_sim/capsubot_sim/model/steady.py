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
on the mechanics) and the Poincare map stays one on (x_dot, xi, xi_dot);
with back-EMF (a gap-dependent inductance) the current depends on the
motion and becomes a fourth component of the map's state (scale 1).
The integrator's results carry its error (below 1e-6 relative at the
default 60 steps per natural period, see model._kernel) on top of `tol`.

Evaluation (evaluate, evaluate_grid, or average_unconverged=True): what the
model predicts a lab would measure, for every point, with a status:

* 'converged': the T-periodic steady state above;
* 'averaged': no T-periodic orbit converged (a cycle of several periods, a
  quasi-periodic or chaotic motion, or one that settles too slowly), so the
  motion is continued from where the search left it, after its transient,
  for average_blocks blocks of block_periods whole periods, and V is the
  long-run average (x(t_end) - x(t_start)) / (t_end - t_start), what x_t / t
  measures; velocity_spread is the sample standard deviation of the blocks'
  averages (its standard error about spread / sqrt(average_blocks)). On a
  cycle of two periods (method 'period-2') the mean over the two is that
  average exactly (spread 0); a continuation that settles on a T-periodic
  orbit after all gives a 'converged' steady state;
* 'infeasible' (with `reason`): the motion diverges ('diverged'), or leaves
  the model's validity: the linear force law reverses, 1 + force_gradient xi
  <= 0 somewhere on the orbit ('force_reversal'), or the core swings
  further than excursion_limit on a side without a stop ('excursion';
  default 1 m: a capsule's core does not travel a metre). Its velocity is
  no prediction (NaN where diverged); `infeasibility` says how far beyond
  the bound it is (for penalties in an optimiser);
* 'unsolved': not converged and no averaging asked (steady_state's default).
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

#: Default bound of the core's excursion |xi| on a side without a stop (m).
DEFAULT_EXCURSION_LIMIT = 1.0
#: Default long-run averaging: blocks of whole periods (an even number, so that a cycle of two
#: periods averages exactly) after the transient the steady-state search simulated.
DEFAULT_AVERAGE_BLOCKS = 20
DEFAULT_BLOCK_PERIODS = 30

STATUS_NAMES = {
    _kernel.STATUS_CONVERGED: 'converged',
    _kernel.STATUS_AVERAGED: 'averaged',
    _kernel.STATUS_INFEASIBLE: 'infeasible',
    _kernel.STATUS_UNSOLVED: 'unsolved',
}
REASON_NAMES = {
    _kernel.REASON_NONE: '',
    _kernel.REASON_DIVERGED: 'diverged',
    _kernel.REASON_FORCE_REVERSAL: 'force_reversal',
    _kernel.REASON_EXCURSION: 'excursion',
}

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
    force law reverses the force, and the orbit lies outside what it models;
    status, reason, velocity_spread, infeasibility: the evaluation (see the
    module docstring; velocity is the long-run average where 'averaged');
    xi_min, xi_max: the extremes of the core's offset xi over the period
    (over the averaged periods where 'averaged') (m); impacts: impacts on the
    stops per period; contact_time: time per period the core rests on a stop
    (s); impact_loss: kinetic energy lost in impacts per period (J).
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
    status: str
    reason: str
    velocity_spread: float
    infeasibility: float
    xi_min: float
    xi_max: float
    impacts: float
    contact_time: float
    impact_loss: float

    @property
    def usable(self) -> bool:
        """True when velocity is the model's prediction: status 'converged' or 'averaged'."""
        return self.status in ('converged', 'averaged')

    @property
    def stop_hit(self) -> bool:
        """True when the core reaches a stop over the period (an impact or a resting contact)."""
        return self.impacts > 0.0 or self.contact_time > 0.0

    def explain(self, params: ModelParams, excursion_limit: float = DEFAULT_EXCURSION_LIMIT) -> str:
        """One sentence on the status: how the velocity was found, or why the point is infeasible."""
        if self.status == 'converged':
            return f'converged ({self.method}, {self.periods} periods, residual {self.residual:.1e})'
        if self.status == 'averaged':
            return (f'averaged: no T-periodic steady state ({self.method}); the long-run average over whole '
                    f'periods after the transient, spread {self.velocity_spread:.3g} m/s between blocks')
        if self.status == 'unsolved':
            return f'NOT converged ({self.method}, residual {self.residual:.1e})'
        if self.reason == 'diverged':
            return 'infeasible: the motion grows without bound (diverged)'
        if self.reason == 'force_reversal':
            weakest = min(1.0 + params.force_gradient * self.xi_min, 1.0 + params.force_gradient * self.xi_max)
            return (f'infeasible: the force law reverses, 1 + force_gradient * xi = {weakest:.3g} <= 0 with '
                    f'xi in [{self.xi_min:.4g}, {self.xi_max:.4g}] m')
        return (f'infeasible: the core swings to xi in [{self.xi_min:.4g}, {self.xi_max:.4g}] m, beyond '
                f'{excursion_limit:g} m on a side without a stop')


@dataclasses.dataclass(frozen=True)
class GridResult:
    """Steady states of many PWM points; arrays align with the input `period` and `duty`.

    Fields as in SteadyState (velocity m/s, distance m, works J, times s);
    method, status and reason hold the names of SteadyState's; orbit: (x_dot
    m/s, xi m, xi_dot m/s) at the period boundary per point (n x 3);
    orbit_current: the coil current there (-).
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
    status: np.ndarray
    reason: np.ndarray
    velocity_spread: np.ndarray
    infeasibility: np.ndarray
    xi_min: np.ndarray
    xi_max: np.ndarray
    impacts: np.ndarray
    contact_time: np.ndarray
    impact_loss: np.ndarray
    orbit_current: np.ndarray

    def __len__(self) -> int:
        return len(self.period)

    @property
    def usable(self) -> np.ndarray:
        """Where velocity is the model's prediction: status 'converged' or 'averaged'."""
        return (self.status == 'converged') | (self.status == 'averaged')

    @property
    def stop_hit(self) -> np.ndarray:
        """Where the core reaches a stop over the period."""
        return (self.impacts > 0.0) | (self.contact_time > 0.0)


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
    """Scales of the map's state (x_dot, xi, xi_dot[, current]) from the force amplitude (N)."""
    ref = amplitude if amplitude > 0.0 else params.N
    v_ref = ref * params.omega / params.c
    if params.back_emf:
        return np.array([v_ref, ref / params.c, v_ref, 1.0])
    return np.array([v_ref, ref / params.c, v_ref])


def _check_evaluation(average_blocks: int, block_periods: int, excursion_limit: float) -> tuple[int, int, float]:
    for name, value in (('average_blocks', average_blocks), ('block_periods', block_periods)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
    if isinstance(excursion_limit, bool) or not isinstance(excursion_limit, (int, float, np.floating)) \
            or not (math.isfinite(excursion_limit) and excursion_limit >= 0.0):
        raise ValueError(f'excursion_limit must be finite and >= 0 m (0: no limit), got {excursion_limit!r}')
    return int(average_blocks), int(block_periods), float(excursion_limit)


def _dimensionless(params: ModelParams, velocity, amplitude: float):
    if amplitude == 0.0:
        return velocity * 0.0
    return velocity * params.c / (amplitude * params.omega)


def _constants(params: ModelParams, steps_per_period: float | None) -> np.ndarray:
    if steps_per_period is None or params.closed_form:
        return params.kernel_constants
    return params.integrator_constants(steps_per_period)


def _solve(params: ModelParams, pieces: np.ndarray, durations: np.ndarray, force_amplitude: float,
           tol: float, max_periods: int, steps_per_period: float | None = None, *,
           average_blocks: int = 0, block_periods: int = DEFAULT_BLOCK_PERIODS,
           excursion_limit: float = DEFAULT_EXCURSION_LIMIT) -> SteadyState:
    """Evaluation of one period of pieces (forces N for closed-form models, else drives u);
    average_blocks > 0 averages where no steady state converges."""
    _check_friction(params)
    constants = _constants(params, steps_per_period)
    period = float(durations.sum())
    scales = _scales(params, force_amplitude)
    orbit = np.empty(scales.size)
    start = np.empty(scales.size)
    _kernel.rest_state(constants, pieces, durations, scales, start)
    acc = np.empty(_kernel.N_ACC)
    velocity, residual, method, periods, multiplier, status, reason, spread, infeasibility = \
        _kernel.evaluate_orbit(constants, pieces, durations, period, scales, start, COLD_START_PERIODS,
                               tol, max_periods, average_blocks, block_periods, excursion_limit, orbit, acc)
    v, xi, w = orbit[:3] * scales[:3]
    if not (np.all(np.isfinite(orbit)) and math.isfinite(velocity)):  # grew without bound: no orbit
        v = xi = w = 0.0
        velocity = math.nan
    if params.closed_form:
        current = 0.0  # follows the voltage; not part of the state
        slip = _kernel.select_mode(constants, float(v), float(xi), float(w), float(pieces[0]))
    else:
        current = float(orbit[3] if params.back_emf and math.isfinite(orbit[3])
                        else _kernel.periodic_current(constants, pieces, durations))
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
        status=STATUS_NAMES[int(status)],
        reason=REASON_NAMES[int(reason)],
        velocity_spread=float(spread),
        infeasibility=float(infeasibility),
        xi_min=float(acc[_kernel.ACC_XI_MIN]),
        xi_max=float(acc[_kernel.ACC_XI_MAX]),
        impacts=float(acc[_kernel.ACC_IMPACTS]),
        contact_time=float(acc[_kernel.ACC_CONTACT_TIME]),
        impact_loss=float(acc[_kernel.ACC_IMPACT_LOSS]),
    )


def steady_state(params: ModelParams, period: float, duty: float, force: float | None = None, *,
                 amplitude: float | None = None, tol: float = DEFAULT_TOL,
                 max_periods: int = DEFAULT_MAX_PERIODS,
                 steps_per_period: float | None = None, average_unconverged: bool = False,
                 average_blocks: int = DEFAULT_AVERAGE_BLOCKS, block_periods: int = DEFAULT_BLOCK_PERIODS,
                 excursion_limit: float = DEFAULT_EXCURSION_LIMIT) -> SteadyState:
    """Steady state under PWM, eq. (4)/(14): on-voltage `amplitude` (V) during duty*period of each period (s).

    amplitude defaults to the nominal voltage (force F0); closed-form models
    may be given the force while on instead (`force`, N). Starts from rest;
    tol and the result are described in SteadyState and the module
    docstring; max_periods bounds the periods simulated in the search (the
    Jacobian for `multiplier` and the verifying period come on top);
    steps_per_period: the integrator's accuracy (models with coil lag or a
    force gradient; default 60). average_unconverged: where no steady state
    converges, the long-run average over average_blocks x block_periods
    whole periods (status 'averaged', see the module docstring; evaluate()
    sets it); excursion_limit: the bound of |xi| on a side without a stop
    (m, 0: none). Raises ValueError naming an invalid argument.
    """
    period = _check_period(period, params)
    duty = _check_duty(duty)
    drive, force_amplitude = _drive(params, force, amplitude)
    tol, max_periods = _check_solver(tol, max_periods)
    average_blocks, block_periods, excursion_limit = _check_evaluation(average_blocks, block_periods,
                                                                       excursion_limit)
    on = duty * period
    return _solve(params, np.array([drive, 0.0]), np.array([on, period - on]), force_amplitude, tol,
                  max_periods, steps_per_period, average_blocks=average_blocks if average_unconverged else 0,
                  block_periods=block_periods, excursion_limit=excursion_limit)


def evaluate(params: ModelParams, period: float, duty: float, force: float | None = None,
             **options) -> SteadyState:
    """What the model predicts for one PWM point, never nothing: steady_state with average_unconverged.

    The result's status is 'converged', 'averaged' (the long-run average over whole periods, with
    velocity_spread) or 'infeasible' (with reason); options as for steady_state.
    """
    return steady_state(params, period, duty, force, average_unconverged=True, **options)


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
                retry_from_rest: bool = True, average_blocks: int = 0, block_periods: int = DEFAULT_BLOCK_PERIODS,
                excursion_limit: float = DEFAULT_EXCURSION_LIMIT) -> tuple[np.ndarray, ...]:
    """Evaluations of a chunk; seeds (n x map dimension, scaled orbits, NaN rows: none) start points there.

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
    orbit = np.empty((n, _kernel.map_dimension(constants)))
    status = np.zeros(n, dtype=np.int64)
    reason = np.zeros(n, dtype=np.int64)
    spread = np.empty(n)
    infeasibility = np.empty(n)
    if seeds is not None:
        seeded = np.all(np.isfinite(seeds), axis=1)
        orbit[seeded] = seeds[seeded]
        method[seeded] = _kernel.METHOD_NEWTON
        warm = np.where(seeded, np.arange(n), warm)
    _kernel.steady_grid(constants, periods, duties, amplitude, warm, COLD_START_PERIODS, tol, max_periods,
                        retry_from_rest, average_blocks, block_periods, excursion_limit, velocity, residual,
                        method, n_periods, multiplier, acc, orbit, status, reason, spread, infeasibility)
    return velocity, residual, method, n_periods, multiplier, acc, orbit, status, reason, spread, infeasibility


def steady_state_grid(params: ModelParams, periods, duties, force: float | None = None, *,
                      amplitude: float | None = None, tol: float = DEFAULT_TOL,
                      max_periods: int = DEFAULT_MAX_PERIODS, jobs: int = 1,
                      progress: Callable[[int], None] | None = None,
                      steps_per_period: float | None = None,
                      start_orbits: np.ndarray | None = None, retry_from_rest: bool = True,
                      average_unconverged: bool = False, average_blocks: int = DEFAULT_AVERAGE_BLOCKS,
                      block_periods: int = DEFAULT_BLOCK_PERIODS,
                      excursion_limit: float = DEFAULT_EXCURSION_LIMIT) -> GridResult:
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
    average_unconverged, average_blocks, block_periods, excursion_limit: the
    evaluation, as for steady_state (evaluate_grid sets average_unconverged).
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
    average_blocks, block_periods, excursion_limit = _check_evaluation(average_blocks, block_periods,
                                                                       excursion_limit)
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
        seeds = start[order] / scales[:3]
        if params.back_emf:  # the current starts from the coil's periodic orbit at xi = 0, then Newton
            current = np.array([_kernel.periodic_current(constants, np.array([drive, 0.0]),
                                                         np.array([d * p, (1.0 - d) * p]))
                                for p, d in zip(p_sorted, d_sorted, strict=True)])
            seeds = np.column_stack((seeds, current))
    n_chunks = max(1, min(n, 8 * jobs if jobs > 1 else max(1, n // 1000)))
    bounds = np.linspace(0, n, n_chunks + 1).astype(np.int64)
    chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=False) if b > a]

    def chunk_args(a: int, b: int):
        local_warm = warm[a:b] - a
        local_warm[local_warm < 0] = -1
        return (constants, p_sorted[a:b], d_sorted[a:b], drive, local_warm, tol, max_periods,
                None if seeds is None else seeds[a:b], bool(retry_from_rest),
                average_blocks if average_unconverged else 0, block_periods, excursion_limit)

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
    (velocity, residual, method, n_periods, multiplier, acc, orbit, status, reason, spread,
     infeasibility) = (np.concatenate([part[i] for part in parts]) for i in range(11))
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.arange(n)

    def back(values: np.ndarray) -> np.ndarray:
        return values[inverse]

    method_names = np.array([METHOD_NAMES[code] for code in range(4)], dtype=object)
    status_names = np.array([STATUS_NAMES[code] for code in range(4)], dtype=object)
    reason_names = np.array([REASON_NAMES[code] for code in range(4)], dtype=object)
    velocity = back(velocity)
    method = back(method)
    acc = back(acc)
    orbit = back(orbit)
    if params.closed_form:
        orbit_current = np.zeros(n)
    elif params.back_emf:
        orbit_current = orbit[:, 3].copy()
    else:
        on = duty_array * period_array
        orbit_current = np.array([_kernel.periodic_current(constants, np.array([drive, 0.0]),
                                                           np.array([t_on, p - t_on]))
                                  for p, t_on in zip(period_array, on, strict=True)])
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
        orbit=orbit[:, :3] * scales[:3],
        status=status_names[back(status)],
        reason=reason_names[back(reason)],
        velocity_spread=back(spread),
        infeasibility=back(infeasibility),
        xi_min=acc[:, _kernel.ACC_XI_MIN].copy(),
        xi_max=acc[:, _kernel.ACC_XI_MAX].copy(),
        impacts=acc[:, _kernel.ACC_IMPACTS].copy(),
        contact_time=acc[:, _kernel.ACC_CONTACT_TIME].copy(),
        impact_loss=acc[:, _kernel.ACC_IMPACT_LOSS].copy(),
        orbit_current=orbit_current,
    )


def evaluate_grid(params: ModelParams, periods, duties, force: float | None = None, **options) -> GridResult:
    """What the model predicts at many PWM points, never nothing: steady_state_grid with average_unconverged.

    status per point 'converged', 'averaged' or 'infeasible' (with reason); options as for
    steady_state_grid.
    """
    return steady_state_grid(params, periods, duties, force, average_unconverged=True, **options)
