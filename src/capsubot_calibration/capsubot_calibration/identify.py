"""Identification of model parameters from measured average velocities (no rclpy).

Measurements are points (capsubot_calibration.points.MeasuredPoints: period
T s, duty tau, on-voltage U0 V, average velocity V m/s, optionally its
standard uncertainty m/s): a table a lab already has (points.read_points_csv)
or the stretches of recorded sweeps (recorded_points.measured_points).
`identify` fits any subset of the ModelParams fields by weighted least
squares (scipy.optimize.least_squares, trust-region reflective within
physical bounds, parameters scaled to order one), the model's V being the steady state of capsubot_sim.model for each
point. It reports 95 % confidence intervals (Student t with n - p degrees of
freedom on the linearised covariance), the correlation matrix, the residual,
and says which parameters the data do not determine: a confidence interval
wider than the value itself (or than the parameter's typical scale when the
value is near zero), a correlation of |r| > 0.98 with another fitted
parameter, a Jacobian of deficient rank (the data do not change with some
combination), or a value stuck at its bound. Such a parameter's number is
not a measurement; the result marks it and `identified_params` leaves it at
its starting value.

Weights: 1 / uncertainty when every point has one; the covariance is then
scaled by max(1, chi2 / dof), so intervals never claim more than the scatter
shows. Without uncertainties, unit weights and the covariance scaled by the
residual variance (as scipy's curve_fit does).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import multiprocessing
import sys
import threading
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams, steady_state_grid
from capsubot_sim.model.params import FIELDS, UNITS

CONFIDENCE = 0.95
# A parameter is not identifiable when its 95 % half-width exceeds this share of its size ...
MAX_RELATIVE_HALF_WIDTH = 1.0
# ... or when it correlates more strongly than this with another fitted parameter ...
MAX_CORRELATION = 0.98
# ... or when a singular value of the column-normalised Jacobian falls below this share of
# the largest (above the finite-difference noise of ~DIFF_STEP).
RANK_TOLERANCE = 1e-4
# Typical sizes (SI) of the parameters: the scale they are fitted in, and the size below
# which a value counts as "near zero" for the interval test.
TYPICAL_SCALE = {'M': 0.1, 'm': 0.05, 'c': 100.0, 'F0': 1.0, 'mu': 0.1, 'g': 10.0, 'nominal_voltage': 10.0,
                 'coil_time_constant': 1e-3, 'force_exponent': 1.0, 'force_gradient': 10.0}
# Physical bounds of the fit (the model's own ranges, closed to keep least_squares finite).
BOUNDS = {'M': (1e-4, 100.0), 'm': (1e-4, 100.0), 'c': (1e-3, 1e6), 'F0': (0.0, 1e3), 'mu': (0.0, 10.0),
          'g': (0.01, 100.0), 'nominal_voltage': (0.01, 1e3), 'coil_time_constant': (0.0, 1.0),
          'force_exponent': (0.1, 10.0), 'force_gradient': (-1e4, 1e4)}
# Relative finite-difference step of the Jacobian (the model's V is accurate to ~1e-8 relative).
DIFF_STEP = 1e-5


def predict(params: ModelParams, points: MeasuredPoints, start_orbits: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V m/s, converged, orbits n x 3) of the model's steady state at every point, one grid per on-voltage.

    start_orbits: orbits of a nearby model (e.g. from the previous call) to start Newton from.
    """
    velocity = np.empty(len(points))
    converged = np.empty(len(points), dtype=bool)
    orbits = np.empty((len(points), 3))
    for amplitude in np.unique(points.amplitude):
        at = np.flatnonzero(points.amplitude == amplitude)
        result = steady_state_grid(params, points.period[at], points.duty[at], amplitude=float(amplitude),
                                   start_orbits=None if start_orbits is None else start_orbits[at])
        velocity[at] = result.velocity
        converged[at] = result.converged
        orbits[at] = np.where(result.converged[:, np.newaxis], result.orbit, np.nan)
    return velocity, converged, orbits


@dataclasses.dataclass(frozen=True)
class Identification:
    """The result of identify (SI; see the module docstring for the statistics).

    params: the model at the fitted values (every fitted parameter, identifiable or not);
    start: the model the fit started from; fitted: the names fitted; values,
    standard_errors, ci95 (name -> (low, high)): per fitted parameter;
    correlations: p x p matrix in the order of `fitted`; not_identifiable:
    name -> why the data do not determine it; residual_rms_mps: RMS of
    measured - fitted V; chi2_reduced: weighted chi-square / dof; weighted:
    uncertainties were used; points, dof; predicted: fitted V at each point
    (m/s); unconverged_points: points where the fitted model has no steady
    state; converged, message, evaluations: of least_squares.
    """

    params: ModelParams
    start: ModelParams
    fitted: tuple[str, ...]
    values: dict
    standard_errors: dict
    ci95: dict
    correlations: np.ndarray
    not_identifiable: dict
    residual_rms_mps: float
    chi2_reduced: float
    weighted: bool
    points: int
    dof: int
    predicted: np.ndarray
    unconverged_points: int
    converged: bool
    message: str
    evaluations: int

    @property
    def identified_params(self) -> ModelParams:
        """The model with the identifiable parameters fitted and the others at their starting values."""
        return self.start.replace(**{name: self.values[name] for name in self.fitted
                                     if name not in self.not_identifiable})

    def as_dict(self) -> dict:
        """JSON form: parameters (None where not identifiable), ci95, residual_rms_mps, points, ..."""
        def finite(value):
            return float(value) if math.isfinite(value) else None

        return {
            'parameters': {name: (None if name in self.not_identifiable else self.values[name])
                           for name in self.fitted},
            'ci95': {name: [finite(low), finite(high)] for name, (low, high) in self.ci95.items()},
            'standard_errors': {name: finite(value) for name, value in self.standard_errors.items()},
            'fitted_values': dict(self.values),
            'correlations': {a: {b: finite(self.correlations[i, j]) for j, b in enumerate(self.fitted)}
                             for i, a in enumerate(self.fitted)},
            'not_identifiable': dict(self.not_identifiable),
            'residual_rms_mps': self.residual_rms_mps,
            'chi2_reduced': self.chi2_reduced,
            'weighted': self.weighted,
            'points': self.points,
            'dof': self.dof,
            'unconverged_points': self.unconverged_points,
            'converged': self.converged,
            'message': self.message,
            'evaluations': self.evaluations,
            'model': self.identified_params.as_dict(),
            'units': {name: UNITS[name] or '1' for name in self.fitted},
        }

    def summary_text(self) -> str:
        """A short human-readable report."""
        lines = [f'fitted {len(self.fitted)} parameter(s) to {self.points} points '
                 f'({"weighted by their uncertainties" if self.weighted else "unit weights"}); '
                 f'least_squares: {self.message} ({self.evaluations} model evaluations)']
        width = max(len(name) for name in self.fitted)
        for name in self.fitted:
            low, high = self.ci95[name]
            unit = UNITS[name]
            verdict = f'  NOT IDENTIFIABLE: {self.not_identifiable[name]}' if name in self.not_identifiable \
                else ''
            lines.append(f'  {name:<{width}} = {self.values[name]:.6g} {unit}'.rstrip()
                         + f'   95 % CI [{low:.6g}, {high:.6g}]{verdict}')
        if len(self.fitted) > 1:
            lines.append('  correlations: ' + ', '.join(
                f'{a}/{b} {self.correlations[i, j]:+.3f}' for i, a in enumerate(self.fitted)
                for j, b in enumerate(self.fitted) if j > i))
        lines.append(f'  residual RMS {self.residual_rms_mps:.4g} m/s, chi2/dof {self.chi2_reduced:.3g} '
                     f'({self.dof} dof)')
        if self.unconverged_points:
            lines.append(f'  warning: the fitted model has no steady state at {self.unconverged_points} point(s)')
        if self.not_identifiable:
            several = len(self.not_identifiable) > 1
            lines.append('  the data do not determine ' + ', '.join(self.not_identifiable)
                         + (': leave them out of --fit (they keep their starting values)' if several else
                            ': leave it out of --fit (it keeps its starting value)')
                         + ' or add measurements that depend on ' + ('them' if several else 'it'))
        return '\n'.join(lines)


def check_fit_names(fit: Sequence[str]) -> tuple[str, ...]:
    """The fitted names, validated: known ModelParams fields, no repeats, at least one."""
    names = tuple(str(name).strip() for name in fit)
    unknown = [name for name in names if name not in FIELDS]
    if unknown:
        raise ValueError(f'--fit: unknown parameter(s) {unknown}; known: {", ".join(FIELDS)}')
    if not names:
        raise ValueError('--fit: name at least one parameter')
    if len(set(names)) != len(names):
        raise ValueError(f'--fit: a parameter named twice in {list(names)}')
    return names


def _starting_value(start: ModelParams, name: str) -> float:
    """Where the fit starts: the start model's value, moved off a bound it sits on."""
    value = getattr(start, name)
    low, high = BOUNDS[name]
    if name == 'coil_time_constant' and value <= low:
        return 0.1 / start.omega  # a lag of a tenth of the mechanical time scale
    return min(max(value, low), high)


def _pool(jobs: int):
    if jobs <= 1:
        return None
    threaded = threading.active_count() > 1 or 'rclpy' in sys.modules
    context = multiprocessing.get_context('forkserver' if threaded else 'fork')
    return concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context)


def _evaluate(params: ModelParams, points: MeasuredPoints, start_orbits: np.ndarray | None = None) -> np.ndarray:
    return predict(params, points, start_orbits)[0]


def identify(points: MeasuredPoints, fit: Sequence[str], start: ModelParams | None = None, *,
             jobs: int = 1, max_evaluations: int = 400,
             progress: Callable[[int], None] | None = None) -> Identification:
    """Fit the parameters named in `fit` to the points, the others fixed at `start` (Table 1 by default).

    jobs > 1 evaluates the Jacobian's columns in that many processes;
    max_evaluations bounds the model evaluations of all points;
    progress(evaluations) is called after each. Raises ValueError for bad input.
    """
    from scipy import optimize, stats

    names = check_fit_names(fit)
    start = ModelParams() if start is None else start
    n, p = len(points), len(names)
    if n <= p:
        raise ValueError(f'{n} point(s) cannot determine {p} parameter(s): need more points than parameters')
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f'jobs must be an integer >= 1, got {jobs!r}')
    weighted = points.has_uncertainties
    sigma = points.uncertainty if weighted else np.ones(n)
    scale = np.array([max(abs(_starting_value(start, name)), TYPICAL_SCALE[name]) for name in names])
    lower = np.array([BOUNDS[name][0] for name in names]) / scale
    upper = np.array([BOUNDS[name][1] for name in names]) / scale
    theta0 = np.array([_starting_value(start, name) for name in names]) / scale
    evaluations = 0

    def model_at(theta: np.ndarray) -> ModelParams:
        return start.replace(**{name: float(value) for name, value in zip(names, theta * scale, strict=True)})

    def counted(count: int) -> None:
        nonlocal evaluations
        evaluations += count
        if progress is not None:
            progress(evaluations)

    seeds = None  # orbits of the latest evaluation: Newton starts there (one or two steps away)

    def residuals(theta: np.ndarray) -> np.ndarray:
        nonlocal seeds
        velocity, _, orbits = predict(model_at(theta), points, seeds)
        seeds = orbits
        counted(1)
        return (velocity - points.velocity) / sigma

    pool = _pool(min(jobs, p))

    def jacobian(theta: np.ndarray, *_args) -> np.ndarray:
        base = residuals_cache.get(theta.tobytes())
        if base is None:
            base = residuals(theta)
        steps = []
        for j in range(p):
            step = DIFF_STEP * max(abs(theta[j]), 1.0)
            if theta[j] + step > upper[j]:
                step = -step
            steps.append(step)
        trials = []
        for j in range(p):
            shifted = theta.copy()
            shifted[j] += steps[j]
            trials.append(model_at(shifted))
        if pool is None:
            velocities = [_evaluate(model, points, seeds) for model in trials]
        else:
            velocities = list(pool.map(_evaluate, trials, [points] * p, [seeds] * p))
        counted(p)
        return np.column_stack([((v - points.velocity) / sigma - base) / h
                                for v, h in zip(velocities, steps, strict=True)])

    residuals_cache: dict[bytes, np.ndarray] = {}

    def cached_residuals(theta: np.ndarray) -> np.ndarray:
        value = residuals(theta)
        residuals_cache.clear()
        residuals_cache[theta.tobytes()] = value
        return value

    try:
        result = optimize.least_squares(cached_residuals, theta0, jac=jacobian, bounds=(lower, upper),
                                        method='trf', x_scale=1.0, max_nfev=max_evaluations,
                                        xtol=1e-10, ftol=1e-12, gtol=1e-12)
    finally:
        if pool is not None:
            pool.shutdown()
    theta = result.x
    params = model_at(theta)
    predicted, converged, _ = predict(params, points)
    jac = result.jac * (1.0 / scale)[np.newaxis, :]  # d residual / d parameter (SI)
    chi2 = float(np.sum(((predicted - points.velocity) / sigma) ** 2))
    dof = n - p
    chi2_reduced = chi2 / dof
    factor = max(1.0, chi2_reduced) if weighted else chi2_reduced
    covariance, rank_problems = _covariance(jac, names)
    covariance = covariance * factor
    errors = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    with np.errstate(invalid='ignore', divide='ignore'):
        correlations = covariance / np.outer(errors, errors)
    t_value = float(stats.t.ppf(0.5 + CONFIDENCE / 2.0, dof))
    values = {name: float(getattr(params, name)) for name in names}
    ci95 = {name: (values[name] - t_value * errors[i], values[name] + t_value * errors[i])
            for i, name in enumerate(names)}
    problems = _identifiability(names, values, errors * t_value, correlations, rank_problems, theta, lower, upper)
    return Identification(
        params=params, start=start, fitted=names, values=values,
        standard_errors={name: float(errors[i]) for i, name in enumerate(names)},
        ci95=ci95, correlations=correlations, not_identifiable=problems,
        residual_rms_mps=float(np.sqrt(np.mean((predicted - points.velocity) ** 2))),
        chi2_reduced=chi2_reduced, weighted=weighted, points=n, dof=dof, predicted=predicted,
        unconverged_points=int(np.count_nonzero(~converged)), converged=bool(result.success),
        message=str(result.message), evaluations=evaluations)


def _covariance(jac: np.ndarray, names: Sequence[str]) -> tuple[np.ndarray, dict]:
    """(J^T J)^-1 and the rank problems found, in the space of column-normalised J.

    Directions whose normalised singular value is below RANK_TOLERANCE of the
    largest are dropped (pseudo-inverse); a parameter with a share of such a
    direction gets an infinite variance and is reported with its partners.
    """
    p = len(names)
    column = np.linalg.norm(jac, axis=0)
    problems = {names[int(i)]: 'the data do not depend on it' for i in np.flatnonzero(~(column > 0.0))}
    seen = np.flatnonzero(column > 0.0)
    covariance = np.full((p, p), np.nan)
    for i in range(p):
        covariance[i, i] = np.inf
    if seen.size == 0:
        return covariance, problems
    normalised = jac[:, seen] / column[seen]
    _, singular, vt = np.linalg.svd(normalised, full_matrices=False)
    weak = singular < RANK_TOLERANCE * singular[0]
    strong = ~weak
    inner = (vt[strong].T / singular[strong] ** 2) @ vt[strong]
    block = inner / np.outer(column[seen], column[seen])
    covariance[np.ix_(seen, seen)] = block
    for direction in vt[weak]:
        involved = [int(seen[i]) for i in np.flatnonzero(np.abs(direction) > 0.1)]
        for index in involved:
            others = [names[j] for j in involved if j != index]
            problems[names[index]] = ('the data depend only on a combination of it with ' + ', '.join(others)
                                      if others else 'the data hardly depend on it')
    for name in problems:
        i = names.index(name)
        covariance[i, :] = np.nan
        covariance[:, i] = np.nan
        covariance[i, i] = np.inf
    return covariance, problems


def _identifiability(names, values, half_widths, correlations, rank_problems, theta, lower, upper) -> dict:
    """name -> why the data do not determine it, for the fitted parameters that are not identifiable."""
    problems = dict(rank_problems)
    for i, name in enumerate(names):
        if name in problems:
            continue
        size = max(abs(values[name]), 0.1 * TYPICAL_SCALE[name])
        if not math.isfinite(half_widths[i]) or half_widths[i] > MAX_RELATIVE_HALF_WIDTH * size:
            unit = UNITS[name]
            problems[name] = (f'95 % interval +-{half_widths[i]:.3g} {unit}'.rstrip()
                              + f' is wider than the value {values[name]:.3g} itself')
            continue
        partners = [(abs(correlations[i, j]), names[j]) for j in range(len(names))
                    if j != i and math.isfinite(correlations[i, j]) and abs(correlations[i, j]) > MAX_CORRELATION]
        if partners:
            r, other = max(partners)
            problems[name] = f'correlation {r:.3f} with {other}: the data determine only a combination'
            continue
        span = upper[i] - lower[i]
        if theta[i] - lower[i] <= 1e-9 * span or upper[i] - theta[i] <= 1e-9 * span:
            problems[name] = 'the fit ends at the bound of its range'
    return problems


def identification_section(identification: Identification, sources: Sequence[str]) -> Mapping:
    """The `identification:` section of a model file written from a fit (plain YAML types)."""
    record = identification.as_dict()
    return {
        'fitted': list(identification.fitted),
        'not_identifiable': record['not_identifiable'],
        'values': record['fitted_values'],
        'ci95': record['ci95'],
        'correlations': record['correlations'],
        'residual_rms_mps': record['residual_rms_mps'],
        'chi2_reduced': record['chi2_reduced'],
        'points': record['points'],
        'weighted': record['weighted'],
        'sources': list(sources),
        'start': identification.start.as_dict(),
    }
