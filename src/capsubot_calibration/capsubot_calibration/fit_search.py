"""Finding the fit: a global stage over the search box, then local least squares from the best
distinct starts (no rclpy).

Global stage: a scrambled Sobol design (scipy.stats.qmc) of the fitted
parameters' internal coordinates over their search box (fit_space), every
design point one model evaluation from rest, in parallel. Where the fit can
follow the family's similarity (every force and length times lambda gives
every velocity times lambda, FitSpace.similarity), each design point is
moved along it to the velocity scale that fits best, at no cost: the design
then samples the shape of V(T, tau), and its amplitude comes free; mu is
drawn as the ratio of friction to force there (design_box).

Local stage: scipy.optimize.least_squares (trust-region reflective within
the coordinates' bounds, forward-difference Jacobian in parallel columns,
warm starts from the previous evaluation's orbits), first from the start
model (with half of the budget left), then from the design's candidates of lowest
chi2 (sharing the rest), skipping one
within MIN_START_DISTANCE (as a share of the search box) of one already
chosen, and those where the robot hardly moves (no slope to follow). It
stops when a fit is as good as the scatter allows (fit_verdict.explains_well),
when `starts` fits have run (DEFAULT_STARTS), or when the budget is spent; the best is then
restarted from where it stopped (a fresh trust region: the map's kinks stall
trust-region steps) while that lowers chi2 by RESTART_GAIN. The best trial of
all is the result. Every
evaluation, the design's and the Jacobians' included, counts against
max_evaluations; the Jacobian at the result is kept (its evaluations
reserved) for the statistics.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from capsubot_calibration import fit_verdict
from capsubot_calibration.fit_objective import BudgetExhausted, Objective, Trial, effective_sigma
from capsubot_calibration.fit_space import FitSpace

MIN_START_DISTANCE = 0.15
MOVING_SHARE = 0.25
# Restarts of the best local fit at most, each while it lowers chi2 by RESTART_GAIN or more.
RESTARTS = 4
RESTART_GAIN = 0.01
# N / F0 of the design points where the fit follows the similarity: friction below the force, or above it
# by as much as resonance lets the force overcome.
FRICTION_RATIO = (0.15, 1.5)
TOLERANCE = 1e-10  # least_squares' ftol, xtol and gtol


DEFAULT_STARTS = 12
"""Local fits at most. They stop at the first that explains the data, so a good start costs one;
a fit that does not explain them goes on to the next distinct design point. With 4, the end-stops
truth of the acceptance matrix (7 parameters from Table 1) ended at chi2/dof 38 with a backward stop
the core never reached (no gradient to follow back) and a third of the budget spent; the sixth
start found chi2/dof 1.04."""


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """design_points: of the global stage (None: automatic, 16 per parameter rounded up to a power
    of 2 and at most a third of the budget; 0: none, a local fit from the start only); starts:
    local fits at most (DEFAULT_STARTS); seed: of the Sobol design."""

    design_points: int | None = None
    starts: int = DEFAULT_STARTS
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class LocalFit:
    """One local least-squares run: its start's and its result's chi2, evaluations, scipy's message;
    converged: ended by scipy's tolerances; budget_spent: stopped by its share of the budget."""

    start_chi2: float
    chi2: float
    evaluations: int
    message: str
    converged: bool
    budget_spent: bool


@dataclasses.dataclass(frozen=True)
class SearchOutcome:
    """best: the trial of lowest chi2; jacobian: d residual / d u there (None when the budget did not
    allow one); design_points: evaluated in the global stage; local_fits: in the order run;
    converged: the local fit that found best ended by scipy's tolerances (not by the budget)."""

    best: Trial
    jacobian: np.ndarray | None
    design_points: int
    local_fits: tuple[LocalFit, ...]
    converged: bool
    budget_exhausted: bool


def automatic_design_points(parameters: int, max_evaluations: int) -> int:
    """16 per parameter, rounded up to a power of 2, at most a third of the budget (0 below 8)."""
    wanted = 2 ** math.ceil(math.log2(16 * parameters))
    affordable = 2 ** int(math.floor(math.log2(max(max_evaluations // 3, 1))))
    design = min(wanted, affordable)
    return design if design >= 8 else 0


class _Local:
    """least_squares' function and Jacobian over an Objective, with the trials and Jacobians kept."""

    def __init__(self, objective: Objective, first: Trial, reserve: int, limit: int):
        self.objective = objective
        self.trials = {first.u.tobytes(): first}
        self.latest = first
        self.jacobians: dict[bytes, np.ndarray] = {}
        self.reserve = reserve
        self.stop_at = min(objective.evaluations + limit, objective.max_evaluations - reserve)

    def residuals(self, u: np.ndarray) -> np.ndarray:
        key = u.tobytes()
        if key not in self.trials:
            if self.objective.evaluations + 1 > self.stop_at:
                raise BudgetExhausted('local fit: its share of the budget is spent')
            self.latest = self.objective.evaluate(u, seeds=self.latest.prediction.orbits)
            self.trials[key] = self.latest
        return self.trials[key].residuals

    def jacobian(self, u: np.ndarray) -> np.ndarray:
        key = u.tobytes()
        if key not in self.jacobians:
            self.residuals(u)
            if self.objective.evaluations + u.size > self.stop_at:
                raise BudgetExhausted('local fit: its share of the budget is spent')
            self.jacobians[key] = self.objective.jacobian(self.trials[key])
        return self.jacobians[key]

    @property
    def best(self) -> Trial:
        return min(self.trials.values(), key=lambda trial: trial.chi2)


def local_fit(objective: Objective, first: Trial, *, limit: int, reserve: int,
              jacobians: dict[bytes, np.ndarray]) -> tuple[Trial, LocalFit]:
    """least_squares from the trial `first`, with at most `limit` evaluations and `reserve` left over;
    the Jacobians it computed are added to `jacobians` (by u's bytes)."""
    from scipy import optimize

    space = objective.space
    run = _Local(objective, first, reserve, limit)
    start_count = objective.evaluations
    try:
        result = optimize.least_squares(run.residuals, first.u, jac=run.jacobian, bounds=(space.lower, space.upper),
                                        method='trf', x_scale=1.0, ftol=TOLERANCE, xtol=TOLERANCE, gtol=TOLERANCE,
                                        max_nfev=10 * objective.max_evaluations)
        message, converged, spent = str(result.message), bool(result.status > 0), False
    except BudgetExhausted as exhausted:
        message, converged, spent = str(exhausted), False, True
    jacobians.update(run.jacobians)
    best = run.best
    return best, LocalFit(start_chi2=first.chi2, chi2=best.chi2, evaluations=objective.evaluations - start_count,
                          message=message, converged=converged, budget_spent=spent)


def _distinct(candidates: list[tuple[float, np.ndarray]], span: np.ndarray, count: int) -> list[np.ndarray]:
    """The u of up to `count` candidates (rank, u) of lowest rank, none within MIN_START_DISTANCE of another."""
    chosen: list[np.ndarray] = []
    for _, u in sorted(candidates, key=lambda entry: entry[0]):
        if all(np.max(np.abs(u - other) / span) > MIN_START_DISTANCE for other in chosen):
            chosen.append(u)
        if len(chosen) == count:
            break
    return chosen


def design_box(space: FitSpace, sample: np.ndarray) -> list[np.ndarray]:
    """The design's u: the sample (in the unit cube) scaled to the search box; where the fit follows the
    similarity, mu is drawn as the ratio of friction to force N / F0, log-uniform in FRICTION_RATIO,
    where the robot moves (the similarity then sets the scale of both)."""
    box = space.search_lower + sample * (space.search_upper - space.search_lower)
    if space.similarity() is not None:
        f0, mu = space.index['F0'], space.index['mu']
        low, high = (math.log(value) for value in FRICTION_RATIO)
        weight = (space.start.M + space.start.m) * space.start.g
        box[:, mu] = low + sample[:, mu] * (high - low) + box[:, f0] - math.log(weight)
    return [space.clip(u) for u in box]


def moves(objective: Objective, trial: Trial) -> bool:
    """True when the trial's robot moves at MOVING_SHARE of the points or more (|V| above a hundredth
    of the largest measured): a design point where it hardly moves has no slope to follow."""
    scale = 0.01 * float(np.max(np.abs(objective.points.velocity)))
    moving = np.abs(np.nan_to_num(trial.prediction.velocity)) > scale
    return bool(np.mean(moving) >= MOVING_SHARE)


def similar_candidate(objective: Objective, trial: Trial) -> tuple[float, np.ndarray]:
    """(chi2, u) of the design trial moved along the family's similarity (FitSpace.similarity) to the
    velocity scale that fits the points best, by linear least squares in the scale (no evaluation:
    the similar model's velocities are the trial's times the scale); the trial itself where the
    fit cannot follow the similarity or the trial moves nothing."""
    space = objective.space
    usable = trial.prediction.usable
    velocity = trial.prediction.velocity[usable]
    weights = 1.0 / effective_sigma(objective.points, trial.prediction, objective.options)[usable] ** 2
    norm = float(np.sum(weights * velocity ** 2))
    if space.similarity() is None or not norm > 0.0:
        return trial.chi2, trial.u
    factor = float(np.sum(weights * velocity * objective.points.velocity[usable])) / norm
    if not factor > 0.0:
        return trial.chi2, trial.u
    scaled_residuals = trial.residuals.copy()
    scaled_residuals[usable] = (factor * velocity - objective.points.velocity[usable]) * np.sqrt(weights)
    return float(scaled_residuals @ scaled_residuals), space.scaled(trial.u, factor)


def search(objective: Objective, start_u: np.ndarray, settings: SearchSettings) -> SearchOutcome:
    """The global stage and the multi-start local stage (module docstring)."""
    from scipy.stats import qmc

    space = objective.space
    p = len(space)
    reserve = p  # the Jacobian at the result
    start = objective.evaluate(space.clip(start_u))
    design = (automatic_design_points(p, objective.max_evaluations) if settings.design_points is None
              else settings.design_points)
    design = max(0, min(design, objective.remaining - reserve - 2 * (p + 1)))
    candidates: list[tuple[float, np.ndarray]] = []
    if design:
        sample = qmc.Sobol(d=p, scramble=True, seed=settings.seed).random(design)
        candidates = [similar_candidate(objective, trial)
                      for trial in objective.evaluate_many(design_box(space, sample)) if moves(objective, trial)]
    span = np.maximum(space.search_upper - space.search_lower, 1e-12)
    others = [u for u in _distinct(candidates, span, max(1, settings.starts))
              if np.max(np.abs(u - start.u) / span) > MIN_START_DISTANCE][:max(0, settings.starts - 1)]
    jacobians: dict[bytes, np.ndarray] = {}
    fits: list[LocalFit] = []
    tried: list[Trial] = [start]
    best_of_fits: Trial | None = None
    converged = False
    exhausted = False
    for index, first_u in enumerate([start.u] + others):
        left = len(others) + 1 - index
        # The start model's fit gets half of what is left (a start near the truth, the usual
        # case, then converges within it); the design's starts share the rest.
        share = 2 if index == 0 and others else left
        limit = max((objective.remaining - reserve) // share, 0)
        if limit < p + 3:
            exhausted = True
            break
        first = start if index == 0 else objective.evaluate(first_u)
        tried.append(first)
        trial, fit = local_fit(objective, first, limit=limit - (index > 0), reserve=reserve, jacobians=jacobians)
        fits.append(fit)
        if best_of_fits is None or trial.chi2 < best_of_fits.chi2:
            best_of_fits, converged = trial, fit.converged
        exhausted = exhausted or fit.budget_spent
        if fit_verdict.explains_well(objective.points, best_of_fits.residuals, len(objective.points) - p, p):
            break
    best = min(tried, key=lambda t: t.chi2)
    if best_of_fits is not None and best_of_fits.chi2 <= best.chi2:
        best = best_of_fits
    else:
        converged = False
    # A fit that stalled on the map's kinks (its trust region shrunk to nothing) goes on from where it
    # stopped with a fresh trust region, while that still helps.
    for _ in range(RESTARTS):
        limit = objective.remaining - reserve
        if fit_verdict.explains_well(objective.points, best.residuals, len(objective.points) - p, p) \
                or limit < 2 * (p + 1):
            break
        trial, fit = local_fit(objective, best, limit=limit, reserve=reserve, jacobians=jacobians)
        fits.append(fit)
        exhausted = exhausted or fit.budget_spent
        if not trial.chi2 < (1.0 - RESTART_GAIN) * best.chi2:
            break
        best, converged = trial, fit.converged
    jacobian = jacobians.get(best.u.tobytes())
    if jacobian is None and objective.remaining >= p:
        jacobian = objective.jacobian(best)
    return SearchOutcome(best=best, jacobian=jacobian, design_points=design, local_fits=tuple(fits),
                         converged=converged, budget_exhausted=exhausted)
