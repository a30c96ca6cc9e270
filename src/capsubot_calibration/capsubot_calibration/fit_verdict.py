"""The statistics of a fit and its verdict, in this order (no rclpy):

1. does the model explain the data? With uncertainties: not when chi2/dof
   exceeds NOT_EXPLAINED_CHI2_REDUCED and chi2's p-value is below
   NOT_EXPLAINED_P. Without: by the lack-of-fit F test against the scatter
   of repeated points (same T, tau, U), not when F exceeds
   NOT_EXPLAINED_F_RATIO and its p-value is below NOT_EXPLAINED_P; with
   neither uncertainties nor repeats the quality cannot be judged
   ('unverified'). The points that miss most are named.
2. only for a fit that explains them: which parameters the data do not
   determine, from the Jacobian in the internal coordinates (fit_space): a
   direction of its column-normalised SVD below RANK_TOLERANCE of the
   largest (the combination is named), a 95 % interval too wide (log
   coordinates: spanning more than a factor MAX_INTERVAL_FACTOR; shares:
   more than MAX_SHARE_WIDTH of (0, 1); the force gradient: a half-width
   above max(|value|, 10 1/m)), or a value at its bound. A correlation above
   MAX_CORRELATION is listed, not held against the parameter: its interval
   already carries it;
3. otherwise identified.

Intervals: Student t (n - p dof) on the linearised covariance in the
internal coordinates, scaled by max(1, chi2/dof) with uncertainties (never
claiming more than the scatter shows) or by the residual variance without;
mapped back to SI they lie within the physical range.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from capsubot_calibration.fit_objective import EvaluationOptions, Prediction, effective_sigma
from capsubot_calibration.fit_space import GAP_FRACTION, LINEAR, LINEAR_SCALE, LOGIT, FitSpace
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model.params import UNITS

CONFIDENCE = 0.95
NOT_EXPLAINED_CHI2_REDUCED = 2.0
NOT_EXPLAINED_F_RATIO = 4.0
NOT_EXPLAINED_P = 1e-3
# A fit this good needs no further search (fit_search): chi2/dof, or the lack-of-fit F without uncertainties.
GOOD_CHI2_REDUCED = 1.5
GOOD_F_RATIO = 1.5
MAX_CORRELATION = 0.98
RANK_TOLERANCE = 1e-4
MAX_INTERVAL_FACTOR = 4.0
MAX_SHARE_WIDTH = 0.5
WORST_POINTS = 5

IDENTIFIED, NOT_IDENTIFIABLE, NOT_EXPLAINED = 'identified', 'not_identifiable', 'not_explained'
EXPLAINED, UNVERIFIED = 'explained', 'unverified'


@dataclasses.dataclass(frozen=True)
class Statistics:
    """What the fit says (SI): chi2 (weighted, or the residual sum of squares in (m/s)^2 without
    uncertainties), dof, chi2_reduced, residual_rms_mps; quality: 'explained', 'not_explained' or
    'unverified', quality_text; standard_errors, ci95 (name -> (low, high)), correlations (p x p),
    correlated: (name, name, r) of the pairs above MAX_CORRELATION;
    undetermined: name -> why the data do not determine it (the tests of item 2, always made);
    not_identifiable: the same, but empty unless the fit explains the data; verdict: 'identified',
    'not_identifiable' or 'not_explained'; worst_points: dicts of the points that miss most."""

    chi2: float
    dof: int
    chi2_reduced: float
    residual_rms_mps: float
    quality: str
    quality_text: str
    standard_errors: dict
    ci95: dict
    correlations: np.ndarray
    correlated: list
    undetermined: dict
    not_identifiable: dict
    verdict: str
    worst_points: list


def _repeat_groups(points: MeasuredPoints) -> np.ndarray:
    keys = np.round(np.column_stack((points.period, points.duty, points.amplitude)), 9)
    _, groups = np.unique(keys, axis=0, return_inverse=True)
    return groups.reshape(-1)


def fit_quality(points: MeasuredPoints, residuals: np.ndarray, dof: int, parameters: int) -> tuple[str, str]:
    """(quality, one sentence): the first question of the verdict (module docstring)."""
    from scipy import stats

    chi2 = float(residuals @ residuals)
    if points.has_uncertainties:
        reduced = chi2 / dof
        p_value = float(stats.chi2.sf(chi2, dof))
        if reduced > NOT_EXPLAINED_CHI2_REDUCED and p_value < NOT_EXPLAINED_P:
            return NOT_EXPLAINED, (f'chi2/dof = {reduced:.3g} with the stated uncertainties (p = {p_value:.2g}): '
                                   'the residuals are far larger than the measurements scatter')
        return EXPLAINED, f'chi2/dof = {reduced:.3g} with the stated uncertainties (p = {p_value:.2g})'
    lack = _lack_of_fit(points, chi2, parameters)
    if lack is None:
        return UNVERIFIED, ('no uncertainties and no repeated points: whether the model explains the data '
                            'cannot be judged (give velocity_uncertainty_mps, or repeat some points)')
    ratio, dof_lack, dof_pure = lack
    p_value = float(stats.f.sf(ratio, dof_lack, dof_pure))
    text = f'lack of fit F = {ratio:.3g} against the scatter of {dof_pure} repeat(s) (p = {p_value:.2g})'
    if ratio > NOT_EXPLAINED_F_RATIO and p_value < NOT_EXPLAINED_P:
        return NOT_EXPLAINED, text + ': the residuals are far larger than the repeats scatter'
    return EXPLAINED, text


def explains_well(points: MeasuredPoints, residuals: np.ndarray, dof: int, parameters: int) -> bool:
    """True when the fit is as good as the scatter allows (a search need look no further): chi2/dof
    <= GOOD_CHI2_REDUCED with uncertainties, the lack-of-fit F <= GOOD_F_RATIO with repeats."""
    if dof < 1:
        return False
    chi2 = float(residuals @ residuals)
    if points.has_uncertainties:
        return chi2 / dof <= GOOD_CHI2_REDUCED
    lack = _lack_of_fit(points, chi2, parameters)
    return lack is not None and lack[0] <= GOOD_F_RATIO


def _lack_of_fit(points: MeasuredPoints, chi2: float, parameters: int) -> tuple[float, int, int] | None:
    """(F, dof of the lack of fit, dof of the pure error) of the repeats, or None without repeats."""
    groups = _repeat_groups(points)
    n_groups = int(groups.max()) + 1
    means = np.bincount(groups, weights=points.velocity) / np.bincount(groups)
    pure_error = float(np.sum((points.velocity - means[groups]) ** 2))
    dof_pure, dof_lack = len(points) - n_groups, n_groups - parameters
    if dof_pure < 1 or dof_lack < 1 or pure_error <= 0.0:
        return None
    return ((chi2 - pure_error) / dof_lack) / (pure_error / dof_pure), dof_lack, dof_pure


def worst_points(points: MeasuredPoints, prediction: Prediction, residuals: np.ndarray,
                 options: EvaluationOptions, count: int = WORST_POINTS) -> list[dict]:
    """The points of largest |weighted residual|, with what was measured and what the model says."""
    sigma = effective_sigma(points, prediction, options)
    rows = []
    for i in np.argsort(-np.abs(residuals))[:count]:
        usable = bool(prediction.usable[i])
        rows.append({
            'origin': points.origin[i], 'period_s': float(points.period[i]), 'duty': float(points.duty[i]),
            'amplitude_v': float(points.amplitude[i]), 'measured_mps': float(points.velocity[i]),
            'uncertainty_mps': float(sigma[i]) if points.has_uncertainties else None,
            'model_mps': float(prediction.velocity[i]) if usable else None,
            'status': str(prediction.status[i]), 'reason': str(prediction.reason[i]),
            'normalised_residual': float(residuals[i]) if usable else None,
        })
    return rows


def _covariance(jacobian: np.ndarray, names: tuple[str, ...]) -> tuple[np.ndarray, dict]:
    """(J^T J)^-1 in the internal coordinates and the rank problems found (column-normalised SVD).

    Directions below RANK_TOLERANCE of the largest singular value are dropped (pseudo-inverse);
    a parameter with a share of one gets an infinite variance and is reported with its partners
    and the combination the data do determine.
    """
    p = len(names)
    column = np.linalg.norm(jacobian, axis=0)
    problems = {names[int(i)]: 'the data do not depend on it' for i in np.flatnonzero(~(column > 0.0))}
    seen = np.flatnonzero(column > 0.0)
    covariance = np.full((p, p), np.nan)
    np.fill_diagonal(covariance, np.inf)
    if seen.size == 0:
        return covariance, problems
    _, singular, vt = np.linalg.svd(jacobian[:, seen] / column[seen], full_matrices=False)
    weak = singular < RANK_TOLERANCE * singular[0]
    strong = ~weak
    inner = (vt[strong].T / singular[strong] ** 2) @ vt[strong]
    covariance[np.ix_(seen, seen)] = inner / np.outer(column[seen], column[seen])
    for direction in vt[weak]:
        shares = np.flatnonzero(np.abs(direction) > 0.1)
        involved = [int(seen[i]) for i in shares]
        combination = ' '.join(f'{direction[i]:+.2f} u({names[int(seen[i])]})' for i in shares)
        for index in involved:
            others = [names[j] for j in involved if j != index]
            problems[names[index]] = (f'the data depend only on a combination of it with {", ".join(others)} '
                                      f'(they do not see {combination})' if others else 'the data hardly depend on it')
    for name in problems:
        i = names.index(name)
        covariance[i, :] = np.nan
        covariance[:, i] = np.nan
        covariance[i, i] = np.inf
    return covariance, problems


def _interval_problem(space: FitSpace, i: int, value: float, low: float, high: float) -> str | None:
    coordinate = space.coordinates[i]
    unit = UNITS[coordinate.name]
    shown = f'95 % interval [{low:.3g}, {high:.3g}] {unit}'.rstrip()
    if coordinate.kind in (LOGIT, GAP_FRACTION):
        scale = 1.0 if coordinate.kind == LOGIT else space.start.air_gap
        return f'{shown} covers more than half its range' if high - low > MAX_SHARE_WIDTH * scale else None
    if coordinate.kind == LINEAR:
        limit = max(abs(value), LINEAR_SCALE)
        return f'{shown} is wider than +-{limit:.3g} {unit}'.rstrip() if (high - low) / 2.0 > limit else None
    if not (low > 0.0 and high / low <= MAX_INTERVAL_FACTOR):
        return f'{shown} spans more than a factor of {MAX_INTERVAL_FACTOR:g}'
    return None


def statistics(space: FitSpace, points: MeasuredPoints, u: np.ndarray, prediction: Prediction,
               residuals: np.ndarray, jacobian: np.ndarray | None, options: EvaluationOptions,
               covariance_factor: float | None = None) -> Statistics:
    """The statistics and the verdict of the fit at u (module docstring); jacobian: d residual / d u
    there (None: not computed, every interval the whole range); covariance_factor: replaces the
    scaling of the covariance (1: the intervals the stated uncertainties alone would give)."""
    from scipy import stats

    names = space.names
    n, p = len(points), len(names)
    dof = n - p
    chi2 = float(residuals @ residuals)
    quality, quality_text = fit_quality(points, residuals, dof, p)
    usable = prediction.usable
    residual = np.where(usable, prediction.velocity - points.velocity, np.nan)
    rms = float(np.sqrt(np.mean(residual[usable] ** 2))) if usable.any() else math.nan
    if jacobian is None:
        covariance = np.diag(np.full(p, np.inf))
        rank_problems = dict.fromkeys(names, 'no Jacobian (the budget was spent)')
    else:
        covariance, rank_problems = _covariance(jacobian, names)
    if covariance_factor is None:
        covariance_factor = max(1.0, chi2 / dof) if points.has_uncertainties else chi2 / dof
    covariance = covariance * covariance_factor
    errors_u = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    with np.errstate(invalid='ignore', divide='ignore'):
        correlations = covariance / np.outer(errors_u, errors_u)
    t_value = float(stats.t.ppf(0.5 + CONFIDENCE / 2.0, dof))
    model = space.model(u)
    slopes = space.derivative(u)
    standard_errors, ci95, problems = {}, {}, {}
    for i, name in enumerate(names):
        value = float(getattr(model, name))
        standard_errors[name] = float(abs(slopes[i]) * errors_u[i])
        ends = []
        for sign in (-1.0, 1.0):
            shifted = u.copy()
            shifted[i] = np.clip(u[i] + sign * t_value * errors_u[i], space.lower[i], space.upper[i])
            ends.append(float(getattr(space.model(shifted), name)))
        low, high = min(ends), max(ends)
        ci95[name] = (low, high)
        if name in rank_problems:
            problems[name] = rank_problems[name]
            continue
        span = space.upper[i] - space.lower[i]
        why = _interval_problem(space, i, value, low, high)
        if why is None and (u[i] - space.lower[i] <= 1e-6 * span or space.upper[i] - u[i] <= 1e-6 * span):
            why = 'the fit ends at the bound of its range'
        if why is not None:
            problems[name] = why
    correlated = [(names[i], names[j], float(correlations[i, j])) for i in range(p) for j in range(i + 1, p)
                  if math.isfinite(correlations[i, j]) and abs(correlations[i, j]) > MAX_CORRELATION]
    if quality == NOT_EXPLAINED:
        verdict, shown = NOT_EXPLAINED, {}
    else:
        verdict, shown = (NOT_IDENTIFIABLE if problems else IDENTIFIED), problems
    return Statistics(chi2=chi2, dof=dof, chi2_reduced=chi2 / dof, residual_rms_mps=rms, quality=quality,
                      quality_text=quality_text, standard_errors=standard_errors, ci95=ci95,
                      correlations=correlations, correlated=correlated, undetermined=problems,
                      not_identifiable=shown, verdict=verdict,
                      worst_points=worst_points(points, prediction, residuals, options))
