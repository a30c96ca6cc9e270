"""What an identification minimises: the model at every measured point, weighted residuals, and the
count of model evaluations against their budget (no rclpy).

One model evaluation is the model at all the points for one parameter set
(capsubot_sim.model.evaluate_grid, one grid per on-voltage). Each point's
prediction is:

* converged: the steady state's V; residual (V - measured) / sigma;
* averaged (no T-periodic steady state, the long-run average over whole
  periods): the same, with sigma widened by the average's own standard error,
  sigma_eff = hypot(sigma, velocity_spread / sqrt(average_blocks));
* infeasible (the motion diverges, the force law reverses, the core swings
  beyond excursion_limit on a side without a stop): no prediction; the
  residual is a finite penalty that grows with how far beyond the bound the
  motion goes (`infeasibility`, capped at PENALTY_CAP): PENALTY_FACTOR times
  the largest measured |V| over sigma per unit of it, added to the
  residual of the invalid motion's own V where it has one (a steady orbit
  beyond the force law's or the excursion's bound), so that the penalty
  starts from the feasible residual at the bound and the optimiser meets a
  slope there, not a wall; where it has none (diverged, or the long-run
  average left the validity), the cap.
The optimiser never sees a NaN.

sigma is the points' uncertainty when every point has one, else 1 m/s (unit
weights). Several parameter sets are evaluated in parallel in a pool of
processes (the global stage's design, the Jacobian's columns).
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

from capsubot_calibration.fit_space import FitSpace
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import GridResult, ModelParams, evaluate_grid

# Penalty of an infeasible point: PENALTY_FACTOR * max|measured V| / sigma per unit of infeasibility, capped
# at PENALTY_CAP units (a diverged motion's is infinite); see the module docstring.
PENALTY_FACTOR = 2.0
PENALTY_CAP = 10.0
# Step of the finite-difference Jacobian in the internal coordinates (log: a relative step): above the
# ~1e-8 relative accuracy of the steady states and small against the curvature of V.
DIFF_STEP = 1e-5
# How capsubot_sim's integrator says it stalled at an event (a RuntimeError), for predict_points.
INTEGRATOR_STALLED = 'capsule model: no progress'


@dataclasses.dataclass(frozen=True)
class EvaluationOptions:
    """How the model is evaluated at the points (capsubot_sim.model.evaluate_grid's options).

    excursion_limit: the bound of |xi| on a side without a stop (m); max_periods: of the
    steady-state search per point; average_blocks x block_periods: the long-run average where
    no steady state converges.
    """

    excursion_limit: float = 1.0
    max_periods: int = 400
    average_blocks: int = 10
    block_periods: int = 20


@dataclasses.dataclass(frozen=True)
class Prediction:
    """The model at every point (SI): velocity (NaN where infeasible), invalid_velocity (the V of an
    infeasible point's motion where it has one, for the penalty only; NaN elsewhere), status and
    reason (as evaluate_grid's), velocity_spread (m/s), infeasibility, orbits (n x 3, NaN rows where
    no steady state converged: warm starts of the next evaluation), xi_min/xi_max (m), stop_hit."""

    velocity: np.ndarray
    invalid_velocity: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    velocity_spread: np.ndarray
    infeasibility: np.ndarray
    orbits: np.ndarray
    xi_min: np.ndarray
    xi_max: np.ndarray
    stop_hit: np.ndarray

    @property
    def usable(self) -> np.ndarray:
        return self.status != 'infeasible'


def predict_points(params: ModelParams, points: MeasuredPoints, options: EvaluationOptions | None = None,
                   start_orbits: np.ndarray | None = None) -> Prediction:
    """The model's prediction at every point, one evaluate_grid per on-voltage (warm-started from
    start_orbits, n x 3, when given; options default EvaluationOptions()).

    Where the integrator stalls at an event (capsubot_sim's RuntimeError 'capsule model: no
    progress ...'), the points are evaluated one by one, and a point where it stalls again is
    infeasible with the reason 'integrator' (and the cap as its penalty).
    """
    options = EvaluationOptions() if options is None else options
    n = len(points)
    velocity, invalid, spread = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n)
    infeasibility, orbits = np.full(n, math.inf), np.full((n, 3), np.nan)
    xi_min, xi_max, stop_hit = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, dtype=bool)
    status, reason = np.full(n, 'infeasible', dtype=object), np.full(n, 'integrator', dtype=object)
    for at, result in _grids(params, points, options, start_orbits):
        usable = result.usable
        velocity[at] = np.where(usable, result.velocity, np.nan)
        invalid[at] = np.where(usable, np.nan, result.velocity)
        spread[at] = np.where(result.status == 'averaged', result.velocity_spread, 0.0)
        infeasibility[at] = np.where(usable, 0.0, result.infeasibility)
        status[at], reason[at] = result.status, result.reason
        orbits[at] = np.where(result.converged[:, np.newaxis] & usable[:, np.newaxis], result.orbit, np.nan)
        xi_min[at], xi_max[at], stop_hit[at] = result.xi_min, result.xi_max, result.stop_hit
    return Prediction(velocity, invalid, status, reason, spread, infeasibility, orbits, xi_min, xi_max, stop_hit)


def _grids(params: ModelParams, points: MeasuredPoints, options: EvaluationOptions,
           start_orbits: np.ndarray | None) -> list[tuple[np.ndarray, GridResult]]:
    """(indices, evaluate_grid's result) per on-voltage, or per point where the integrator stalled."""
    def grid(at: np.ndarray) -> GridResult:
        return evaluate_grid(params, points.period[at], points.duty[at], amplitude=float(points.amplitude[at[0]]),
                             start_orbits=None if start_orbits is None else start_orbits[at],
                             excursion_limit=options.excursion_limit, max_periods=options.max_periods,
                             average_blocks=options.average_blocks, block_periods=options.block_periods)

    results = []
    for amplitude in np.unique(points.amplitude):
        at = np.flatnonzero(points.amplitude == amplitude)
        try:
            results.append((at, grid(at)))
            continue
        except RuntimeError as error:
            if not str(error).startswith(INTEGRATOR_STALLED):
                raise
        for i in at:
            try:
                results.append((np.array([i]), grid(np.array([i]))))
            except RuntimeError as error:
                if not str(error).startswith(INTEGRATOR_STALLED):
                    raise
    return results


def effective_sigma(points: MeasuredPoints, prediction: Prediction, options: EvaluationOptions) -> np.ndarray:
    """Each point's sigma (m/s; 1 without uncertainties), widened by an averaged point's standard error."""
    sigma = points.uncertainty if points.has_uncertainties else np.ones(len(points))
    return np.hypot(sigma, prediction.velocity_spread / math.sqrt(options.average_blocks))


def weighted_residuals(points: MeasuredPoints, prediction: Prediction, options: EvaluationOptions) -> np.ndarray:
    """(model - measured) / sigma_eff, and the finite penalty at infeasible points (module docstring)."""
    sigma = effective_sigma(points, prediction, options)
    scale = max(float(np.max(np.abs(points.velocity))), 1e-12)
    residuals = np.empty(len(points))
    usable = prediction.usable
    residuals[usable] = (prediction.velocity[usable] - points.velocity[usable]) / sigma[usable]
    bad = ~usable
    penalty = PENALTY_FACTOR * scale / sigma[bad] * np.minimum(prediction.infeasibility[bad], PENALTY_CAP)
    own = (prediction.invalid_velocity[bad] - points.velocity[bad]) / sigma[bad]
    has_own = np.isfinite(own)
    residuals[bad] = np.where(has_own, own + np.where(own < 0.0, -penalty, penalty),
                              PENALTY_FACTOR * scale / sigma[bad] * PENALTY_CAP)
    return residuals


class BudgetExhausted(RuntimeError):
    """The next model evaluation would exceed max_evaluations."""


@dataclasses.dataclass(frozen=True)
class Trial:
    """One model evaluation: internal coordinates u, the model, its prediction, weighted residuals and
    chi2 = sum of their squares."""

    u: np.ndarray
    params: ModelParams
    prediction: Prediction
    residuals: np.ndarray
    chi2: float


def _worker(params: ModelParams, points: MeasuredPoints, options: EvaluationOptions,
            seeds: np.ndarray | None) -> Prediction:
    return predict_points(params, points, options, seeds)


class Objective:
    """The model evaluations of one identification, counted against max_evaluations.

    jobs > 1 evaluates several parameter sets at once in that many processes; progress(count)
    is called after each evaluation; `best` is the trial of lowest chi2 so far. Use as a
    context manager (the pool is closed on exit).
    """

    def __init__(self, space: FitSpace, points: MeasuredPoints, options: EvaluationOptions, *,
                 max_evaluations: int, jobs: int = 1, progress: Callable[[int], None] | None = None):
        self.space, self.points, self.options = space, points, options
        self.max_evaluations = max_evaluations
        self.evaluations = 0
        self.best: Trial | None = None
        self._progress = progress
        self._jobs = jobs
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def __enter__(self) -> Objective:
        return self

    def __exit__(self, *_exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    @property
    def remaining(self) -> int:
        return self.max_evaluations - self.evaluations

    def _count(self, count: int) -> None:
        if self.evaluations + count > self.max_evaluations:
            raise BudgetExhausted(f'the budget of {self.max_evaluations} model evaluations is spent')
        self.evaluations += count

    def _trial(self, u: np.ndarray, params: ModelParams, prediction: Prediction) -> Trial:
        residuals = weighted_residuals(self.points, prediction, self.options)
        trial = Trial(u=np.array(u, dtype=float), params=params, prediction=prediction, residuals=residuals,
                      chi2=float(residuals @ residuals))
        if self.best is None or trial.chi2 < self.best.chi2:
            self.best = trial
        if self._progress is not None:
            self._progress(self.evaluations)
        return trial

    def evaluate(self, u: np.ndarray, seeds: np.ndarray | None = None) -> Trial:
        """The trial at u (one evaluation), warm-started from seeds (orbits n x 3) when given."""
        self._count(1)
        params = self.space.model(u)
        return self._trial(u, params, predict_points(params, self.points, self.options, seeds))

    def evaluate_many(self, us: Sequence[np.ndarray], seeds: np.ndarray | None = None) -> list[Trial]:
        """Trials at several u (one evaluation each), in parallel when jobs > 1."""
        self._count(len(us))
        models = [self.space.model(u) for u in us]
        if self._jobs <= 1 or len(us) <= 1:
            predictions = [predict_points(model, self.points, self.options, seeds) for model in models]
        else:
            pool = self._executor()
            predictions = list(pool.map(_worker, models, [self.points] * len(us), [self.options] * len(us),
                                        [seeds] * len(us)))
        self.evaluations -= len(us)  # counted again one by one, so progress sees each
        trials = []
        for u, model, prediction in zip(us, models, predictions, strict=True):
            self.evaluations += 1
            trials.append(self._trial(u, model, prediction))
        return trials

    def jacobian(self, base: Trial) -> np.ndarray:
        """d residual / d u at base by forward differences (len(u) evaluations, in parallel),
        each column warm-started from base's orbits; a step that would leave the bounds goes back.

        A point averaged at base or in a step has a zero row: its long-run average moves with the
        parameters by more than its slope at so small a step (a motion that never repeats), so a
        difference quotient is noise; it still counts in chi2, and adds no information to the intervals.
        """
        steps = np.where(base.u + DIFF_STEP > self.space.upper, -DIFF_STEP, DIFF_STEP)
        shifted = []
        for j, step in enumerate(steps):
            u = base.u.copy()
            u[j] += step
            shifted.append(u)
        trials = self.evaluate_many(shifted, seeds=base.prediction.orbits)
        columns = []
        for trial, step in zip(trials, steps, strict=True):
            averaged = (base.prediction.status == 'averaged') | (trial.prediction.status == 'averaged')
            columns.append(np.where(averaged, 0.0, (trial.residuals - base.residuals) / step))
        return np.column_stack(columns)

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            # fork is fastest (the workers inherit the loaded kernels) but unsafe once other threads
            # run, e.g. in a ROS process with DDS threads: then forkserver.
            threaded = threading.active_count() > 1 or 'rclpy' in sys.modules
            context = multiprocessing.get_context('forkserver' if threaded else 'fork')
            self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=self._jobs, mp_context=context)
        return self._pool
