"""Identification of model parameters from measured average velocities (no rclpy).

Measurements are points (capsubot_calibration.points.MeasuredPoints: period
T s, duty tau, on-voltage U0 V, average velocity V m/s, optionally its
standard uncertainty m/s): a table a lab already has (points.read_points_csv)
or the stretches of recorded sweeps (recorded_points.measured_points).

`identify` fits the ModelParams fields named in `fit` (or, with fit='auto',
the ones the data determine, fit_selection) by weighted least squares, the
model's V at each point being what capsubot_sim.model.evaluate_grid predicts
(the steady state, else the long-run average; infeasible points penalised,
fit_objective). The parameters are fitted in bounded internal coordinates
(fit_space: log, logit, residual gap), so the model is never asked for an
invalid value and the intervals stay in the physical range. The fit is a
global stage (a Sobol design over the search box, in parallel) followed by
local least squares from the best distinct starts (fit_search); every model
evaluation counts against max_evaluations. The verdict, in this order
(fit_verdict): the model does not explain the data; else some parameters
are not identifiable; else identified. `params` is the fitted model, every
fitted value in it and every other field at the start's value (`fixed`).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from capsubot_calibration import fit_verdict
from capsubot_calibration.fit_objective import EvaluationOptions, Objective, Prediction, predict_points
from capsubot_calibration.fit_search import LocalFit, SearchSettings, search
from capsubot_calibration.fit_space import FitSpace
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams
from capsubot_sim.model.params import FIELDS, UNITS

AUTO = 'auto'
DEFAULT_MAX_EVALUATIONS = 1000
DEFAULT_SETTINGS = SearchSettings()
DEFAULT_OPTIONS = EvaluationOptions()


def predict(params: ModelParams, points: MeasuredPoints, start_orbits: np.ndarray | None = None,
            options: EvaluationOptions = DEFAULT_OPTIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V m/s, NaN where infeasible; usable: converged or averaged; orbits n x 3) of the model at every point."""
    prediction = predict_points(params, points, options, start_orbits)
    return prediction.velocity, prediction.usable, prediction.orbits


@dataclasses.dataclass(frozen=True)
class Identification:
    """The result of identify (SI; see the module docstring).

    params: the fitted model (written by --out); start: the model the fit started from; fitted:
    the names fitted; fixed: every other field with its (start) value; values, standard_errors,
    ci95 (name -> (low, high), within the physical range): per fitted parameter; correlations:
    p x p in the order of `fitted`; statistics: fit_verdict.Statistics (chi2, quality, verdict,
    not_identifiable, worst_points); weighted: uncertainties were used; points, dof;
    prediction: the fitted model at each point; evaluations / max_evaluations: model
    evaluations of all points, every stage counted; design_points: of the global stage;
    local_fits: the local least-squares runs; converged: the best one ended by its tolerances;
    budget_exhausted; selection: the steps of fit='auto' (empty otherwise).
    """

    params: ModelParams
    start: ModelParams
    fitted: tuple[str, ...]
    fixed: dict
    values: dict
    statistics: fit_verdict.Statistics
    weighted: bool
    points: int
    prediction: Prediction
    evaluations: int
    max_evaluations: int
    design_points: int
    local_fits: tuple[LocalFit, ...]
    converged: bool
    budget_exhausted: bool
    selection: tuple = ()

    @property
    def verdict(self) -> str:
        return self.statistics.verdict

    @property
    def not_identifiable(self) -> dict:
        return self.statistics.not_identifiable

    @property
    def ci95(self) -> dict:
        return self.statistics.ci95

    @property
    def standard_errors(self) -> dict:
        return self.statistics.standard_errors

    @property
    def correlations(self) -> np.ndarray:
        return self.statistics.correlations

    @property
    def chi2_reduced(self) -> float:
        return self.statistics.chi2_reduced

    @property
    def residual_rms_mps(self) -> float:
        return self.statistics.residual_rms_mps

    @property
    def dof(self) -> int:
        return self.statistics.dof

    @property
    def predicted(self) -> np.ndarray:
        return self.prediction.velocity

    def as_dict(self) -> dict:
        """JSON form: verdict, parameters (None where not identifiable), ci95, model, fixed, ..."""
        def finite(value):
            return float(value) if math.isfinite(value) else None

        stats = self.statistics
        return {
            'verdict': stats.verdict,
            'quality': stats.quality,
            'quality_text': stats.quality_text,
            'parameters': {name: (None if name in stats.not_identifiable else self.values[name])
                           for name in self.fitted},
            'ci95': {name: [finite(low), finite(high)] for name, (low, high) in stats.ci95.items()},
            'standard_errors': {name: finite(value) for name, value in stats.standard_errors.items()},
            'fitted_values': dict(self.values),
            'correlations': {a: {b: finite(stats.correlations[i, j]) for j, b in enumerate(self.fitted)}
                             for i, a in enumerate(self.fitted)},
            'not_identifiable': dict(stats.not_identifiable),
            'strongly_correlated': [list(pair) for pair in stats.correlated],
            'worst_points': stats.worst_points,
            'residual_rms_mps': finite(stats.residual_rms_mps),
            'chi2': stats.chi2,
            'chi2_reduced': stats.chi2_reduced,
            'weighted': self.weighted,
            'points': self.points,
            'dof': stats.dof,
            'statuses': {status: int(np.count_nonzero(self.prediction.status == status))
                         for status in ('converged', 'averaged', 'infeasible')},
            'evaluations': self.evaluations,
            'max_evaluations': self.max_evaluations,
            'design_points': self.design_points,
            'local_fits': [dataclasses.asdict(fit) for fit in self.local_fits],
            'converged': self.converged,
            'budget_exhausted': self.budget_exhausted,
            'selection': [dict(step) for step in self.selection],
            'model': self.params.as_dict(),
            'fixed': dict(self.fixed),
            'units': {name: UNITS[name] or '1' for name in FIELDS},
        }

    def verdict_text(self) -> str:
        """The verdict as one sentence."""
        stats = self.statistics
        if stats.verdict == fit_verdict.NOT_EXPLAINED:
            text = f'THE MODEL DOES NOT EXPLAIN THESE DATA: {stats.quality_text}'
            if self.budget_exhausted:
                text += (f' (the search stopped at its budget of {self.max_evaluations} evaluations; a larger '
                         '--max-evaluations may find a better fit)')
            return text
        if stats.verdict == fit_verdict.NOT_IDENTIFIABLE:
            return ('the model explains the data, but they do not determine '
                    + ', '.join(stats.not_identifiable) + f' ({stats.quality_text})')
        return f'identified: the model explains the data and they determine every fitted parameter ' \
               f'({stats.quality_text})'

    def summary_text(self) -> str:
        """A short human-readable report: verdict, values with intervals, worst points, what was fixed."""
        stats = self.statistics
        weights = 'weighted by their uncertainties' if self.weighted else 'unit weights'
        lines = [f'fitted {len(self.fitted)} parameter(s) to {self.points} points ({weights}); '
                 f'{self.design_points} design points, {len(self.local_fits)} local fit(s), '
                 f'{self.evaluations} of at most {self.max_evaluations} model evaluations'
                 + ('' if self.converged else ' (the best fit did not reach its tolerances)')]
        for step in self.selection:
            lines.append(f"  --fit auto: {step['note']}")
        lines.append('verdict: ' + self.verdict_text())
        width = max(len(name) for name in self.fitted)
        for name in self.fitted:
            low, high = stats.ci95[name]
            unit = UNITS[name]
            flag = f'  NOT DETERMINED: {stats.not_identifiable[name]}' if name in stats.not_identifiable else ''
            lines.append(f'  {name:<{width}} = {self.values[name]:.6g} {unit}'.rstrip()
                         + f'   95 % CI [{low:.6g}, {high:.6g}]{flag}')
        if len(self.fitted) > 1:
            lines.append('  correlations: ' + ', '.join(
                f'{a}/{b} {stats.correlations[i, j]:+.3f}' for i, a in enumerate(self.fitted)
                for j, b in enumerate(self.fitted) if j > i))
        if stats.correlated:
            lines.append('  strongly correlated (the data determine their combination best; the intervals '
                         'include it): ' + ', '.join(f'{a}/{b} {r:+.3f}' for a, b, r in stats.correlated))
        lines.append(f'  residual RMS {stats.residual_rms_mps:.4g} m/s, chi2/dof {stats.chi2_reduced:.4g} '
                     f'({stats.dof} dof)')
        averaged = int(np.count_nonzero(self.prediction.status == 'averaged'))
        infeasible = int(np.count_nonzero(self.prediction.status == 'infeasible'))
        if averaged:
            lines.append(f'  {averaged} point(s) without a periodic steady state: the long-run average')
        if infeasible:
            lines.append(f'  {infeasible} point(s) where the fitted model has no valid motion (infeasible)')
        if stats.verdict == fit_verdict.NOT_EXPLAINED:
            lines.append('  the points that miss most:')
            for row in stats.worst_points:
                model = 'infeasible: ' + row['reason'] if row['model_mps'] is None else f"{row['model_mps']:.4g} m/s"
                uncertainty = '' if row['uncertainty_mps'] is None else f" +- {row['uncertainty_mps']:.2g}"
                lines.append(f"    {row['origin']}: T {row['period_s']:.4g} s, tau {row['duty']:.3g}, "
                             f"{row['amplitude_v']:g} V: measured {row['measured_mps']:.4g}{uncertainty} m/s, "
                             f'model {model}')
        lines.append('  fixed at the start model: ' + ', '.join(
            f'{name} = {value:.6g} {UNITS[name]}'.rstrip() for name, value in self.fixed.items()))
        return '\n'.join(lines)


def check_fit_names(fit: Sequence[str]) -> tuple[str, ...]:
    """The fitted names, validated: known ModelParams fields, no repeats, at least one."""
    names = tuple(str(name).strip() for name in fit)
    unknown = [name for name in names if name not in FIELDS]
    if unknown:
        raise ValueError(f'--fit: unknown parameter(s) {unknown}; known: {", ".join(FIELDS)} (or auto)')
    if not names:
        raise ValueError('--fit: name at least one parameter (or auto)')
    if len(set(names)) != len(names):
        raise ValueError(f'--fit: a parameter named twice in {list(names)}')
    return names


def _check_common(points: MeasuredPoints, jobs: int, max_evaluations: int) -> None:
    if len(points) == 0:
        raise ValueError('no points to fit')
    for name, value in (('jobs', jobs), ('max_evaluations', max_evaluations)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f'{name} must be an integer >= 1, got {value!r}')


def result_of(space: FitSpace, points: MeasuredPoints, objective: Objective, best, jacobian, *,
              start: ModelParams, design_points: int, local_fits: tuple, converged: bool, budget_exhausted: bool,
              selection: tuple = ()) -> Identification:
    """The Identification of the trial `best` (its Jacobian d residual / d u, or None)."""
    stats = fit_verdict.statistics(space, points, best.u, best.prediction, best.residuals, jacobian,
                                   objective.options)
    params = best.params
    return Identification(
        params=params, start=start, fitted=space.names,
        fixed={name: getattr(params, name) for name in FIELDS if name not in space.names},
        values={name: float(getattr(params, name)) for name in space.names}, statistics=stats,
        weighted=points.has_uncertainties, points=len(points), prediction=best.prediction,
        evaluations=objective.evaluations, max_evaluations=objective.max_evaluations,
        design_points=design_points, local_fits=local_fits, converged=converged,
        budget_exhausted=budget_exhausted, selection=selection)


def identify(points: MeasuredPoints, fit: Sequence[str] | str, start: ModelParams | None = None, *,
             jobs: int = 1, max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
             progress: Callable[[int], None] | None = None,
             ranges: Mapping[str, tuple[float, float]] | None = None,
             settings: SearchSettings = DEFAULT_SETTINGS, options: EvaluationOptions = DEFAULT_OPTIONS,
             candidates: Sequence[str] | None = None) -> Identification:
    """Fit the parameters named in `fit` (or 'auto': those the data determine, among `candidates`)
    to the points, the others fixed at `start` (Table 1 by default).

    jobs: processes evaluating parameter sets at once; max_evaluations: model evaluations of all
    points, every stage counted; progress(evaluations) after each; ranges: name -> (low, high)
    SI, the bounds and search range of a fitted parameter; settings: the global stage and the
    starts; options: how the model is evaluated. Raises ValueError for bad input.
    """
    start = ModelParams() if start is None else start
    _check_common(points, jobs, max_evaluations)
    if (isinstance(fit, str) and fit == AUTO) or list(fit) == [AUTO]:
        from capsubot_calibration.fit_selection import forward_selection
        return forward_selection(points, start, candidates=candidates, jobs=jobs, max_evaluations=max_evaluations,
                                 progress=progress, ranges=ranges, settings=settings, options=options)
    if candidates is not None:
        raise ValueError('candidates are for fit=auto only')
    names = check_fit_names([fit] if isinstance(fit, str) else fit)
    n, p = len(points), len(names)
    if n <= p:
        raise ValueError(f'{n} point(s) cannot determine {p} parameter(s): need more points than parameters')
    space = FitSpace(names, start, ranges)
    with Objective(space, points, options, max_evaluations=max_evaluations, jobs=jobs,
                   progress=progress) as objective:
        if objective.max_evaluations < 2 * p + 2:
            raise ValueError(f'max_evaluations {max_evaluations} is too small for {p} parameter(s): at least '
                             f'{2 * p + 2} (a start, a step and two Jacobians)')
        outcome = search(objective, space.internal(start), settings)
        return result_of(space, points, objective, outcome.best, outcome.jacobian, start=start,
                         design_points=outcome.design_points, local_fits=outcome.local_fits,
                         converged=outcome.converged, budget_exhausted=outcome.budget_exhausted)


def identification_section(identification: Identification, sources: Sequence[str]) -> Mapping:
    """The `identification:` section of a model file written from a fit (plain YAML types): the
    verdict, what was fitted and what fixed, intervals, residual."""
    record = identification.as_dict()
    return {
        'verdict': record['verdict'],
        'quality': record['quality_text'],
        'fitted': list(identification.fitted),
        'fixed': record['fixed'],
        'not_identifiable': record['not_identifiable'],
        'values': record['fitted_values'],
        'ci95': record['ci95'],
        'correlations': record['correlations'],
        'residual_rms_mps': record['residual_rms_mps'],
        'chi2_reduced': record['chi2_reduced'],
        'points': record['points'],
        'weighted': record['weighted'],
        'evaluations': record['evaluations'],
        'sources': list(sources),
        'start': identification.start.as_dict(),
    }
