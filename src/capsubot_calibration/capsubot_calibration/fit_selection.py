"""`--fit auto`: the free parameters the data determine, chosen by the fit itself (no rclpy).

Forward selection from the start model with nothing fitted: in each round
every candidate not yet fitted is added in turn and the enlarged set fitted
(the new parameter first tried at SCREEN_VALUES values across its search
range and its start, the others at the current fit; then local least squares
from the best of those); the candidate whose fit has the lowest chi2 is
taken if it lowers the Bayesian information criterion (chi2 + k ln n with
uncertainties, n ln(RSS / n) + k ln n without) and the data determine every
parameter of the enlarged set (fit_verdict's tests). The selection stops at
the first round where neither holds, when no candidate is left, or at the
budget. If the final set does not explain the data, it is fitted once more
with the global stage (fit_search) with what is left of the budget, in case
the selection ended in a local minimum. Each round is reported.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from capsubot_calibration import fit_verdict
from capsubot_calibration.fit_objective import BudgetExhausted, EvaluationOptions, Objective
from capsubot_calibration.fit_search import LocalFit, SearchSettings, local_fit, search
from capsubot_calibration.fit_space import FitSpace
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams

SCREEN_VALUES = 3
# Evaluations of one candidate's local fit at most, per fitted parameter (a dozen iterations).
LOCAL_EVALUATIONS_PER_PARAMETER = 12


def default_candidates(start: ModelParams) -> tuple[str, ...]:
    """The parameters --fit auto may choose: friction, force and the coil; the force law the start
    model has (gradient, or air gap with the inductance's share); the stops' restitution if it has stops."""
    names = ['mu', 'F0', 'coil_time_constant', 'force_exponent']
    names += ['air_gap', 'inductance_gap_share'] if start.air_gap > 0.0 else ['force_gradient']
    if start.has_stops:
        names.append('restitution')
    return tuple(names)


def information_criterion(chi2: float, n: int, k: int, weighted: bool) -> float:
    """BIC: chi2 + k ln n with uncertainties, n ln(RSS / n) + k ln n without."""
    fit = chi2 if weighted else n * math.log(max(chi2, 1e-300) / n)
    return fit + k * math.log(n)


def _step(added, names, chi2, criterion, accepted, note) -> dict:
    return {'added': added, 'fitted': list(names), 'chi2': chi2, 'criterion': criterion, 'accepted': accepted,
            'note': note}


def forward_selection(points: MeasuredPoints, start: ModelParams, *, candidates: Sequence[str] | None,
                      jobs: int, max_evaluations: int, progress: Callable[[int], None] | None,
                      ranges: Mapping[str, tuple[float, float]] | None, settings: SearchSettings,
                      options: EvaluationOptions):
    """The Identification of the parameters chosen by forward selection (module docstring)."""
    from capsubot_calibration.identify import check_fit_names, result_of

    pool = check_fit_names(default_candidates(start) if candidates is None else candidates)
    ranges = dict(ranges or {})
    unknown = sorted(set(ranges) - set(pool))
    if unknown:
        raise ValueError(f'--range given for {", ".join(unknown)}, which is not a candidate of --fit auto')
    n, weighted = len(points), points.has_uncertainties
    space = FitSpace((), start)
    steps: list[dict] = []
    with Objective(space, points, options, max_evaluations=max_evaluations, jobs=jobs,
                   progress=progress) as objective:
        current = objective.evaluate(np.zeros(0))
        jacobian = np.zeros((n, 0))
        best_criterion = information_criterion(current.chi2, n, 0, weighted)
        steps.append(_step(None, (), current.chi2, best_criterion, True,
                           f'the start model: chi2 {current.chi2:.4g}, criterion {best_criterion:.4g}'))
        exhausted = False
        while len(space) + 1 < n:
            trials = []
            try:
                for name in pool:
                    if name in space.names:
                        continue
                    trial = _try(objective, space, current.params, name, ranges)
                    if trial is not None:
                        trials.append(trial)
            except BudgetExhausted:
                exhausted = True
            if not trials:
                break
            name, wider, best, wider_jacobian = min(trials, key=lambda entry: entry[2].chi2)
            criterion = information_criterion(best.chi2, n, len(wider), weighted)
            # Would the data determine the enlarged set if it fitted them to their uncertainties?
            problems = fit_verdict.statistics(wider, points, best.u, best.prediction, best.residuals,
                                              wider_jacobian, options,
                                              covariance_factor=1.0 if weighted else None).undetermined
            if criterion >= best_criterion:
                steps.append(_step(name, wider.names, best.chi2, criterion, False,
                                   f'adding {name} (the best candidate, chi2 {best.chi2:.4g}) does not lower the '
                                   f'criterion ({criterion:.4g} >= {best_criterion:.4g}): stop'))
                break
            if problems:
                steps.append(_step(name, wider.names, best.chi2, criterion, False,
                                   f'adding {name} (chi2 {best.chi2:.4g}) leaves {", ".join(problems)} not '
                                   'determined: stop'))
                break
            steps.append(_step(name, wider.names, best.chi2, criterion, True,
                               f'added {name}: chi2 {best.chi2:.4g}, criterion {criterion:.4g}'))
            space, current, jacobian, best_criterion = wider, best, wider_jacobian, criterion
            objective.space = space
            if exhausted:
                break
        if not space.names:
            raise ValueError('--fit auto: no candidate parameter improves on the start model '
                             f'(candidates {", ".join(pool)}): nothing to fit')
        design, converged = 0, True
        fits: tuple[LocalFit, ...] = ()
        first = fit_verdict.statistics(space, points, current.u, current.prediction, current.residuals, jacobian,
                                       options)
        if first.verdict == fit_verdict.NOT_EXPLAINED and objective.remaining > 4 * (len(space) + 1):
            outcome = search(objective, current.u, settings)
            design, fits, converged = outcome.design_points, outcome.local_fits, outcome.converged
            if outcome.best.chi2 < current.chi2 and outcome.jacobian is not None:
                current, jacobian = outcome.best, outcome.jacobian
                steps.append(_step(None, space.names, current.chi2, information_criterion(
                    current.chi2, n, len(space), weighted), True,
                    f'the global stage over the chosen set lowered chi2 to {current.chi2:.4g}'))
            exhausted = exhausted or outcome.budget_exhausted
        return result_of(space, points, objective, current, jacobian, start=start, design_points=design,
                         local_fits=fits, converged=converged, budget_exhausted=exhausted, selection=tuple(steps))


def _try(objective: Objective, space: FitSpace, model: ModelParams, name: str, ranges: Mapping):
    """(name, the enlarged space, its best trial, its Jacobian) of adding `name` to the fit at `model`,
    or None where the family has no such combination."""
    names = space.names + (name,)
    try:
        wider = FitSpace(names, model, {key: value for key, value in ranges.items() if key in names})
    except ValueError:
        return None
    objective.space = wider
    try:
        base = wider.internal(model)
        probes = [base]
        for value in np.linspace(wider.search_lower[-1], wider.search_upper[-1], SCREEN_VALUES):
            probe = base.copy()
            probe[-1] = value
            probes.append(probe)
        first = min(objective.evaluate_many(probes), key=lambda trial: trial.chi2)
        jacobians: dict[bytes, np.ndarray] = {}
        limit = LOCAL_EVALUATIONS_PER_PARAMETER * (len(names) + 1)
        best, _ = local_fit(objective, first, limit=min(limit, objective.remaining - len(names)),
                            reserve=len(names), jacobians=jacobians)
        jacobian = jacobians.get(best.u.tobytes())
        if jacobian is None:
            jacobian = objective.jacobian(best)
    finally:
        objective.space = space
    return name, wider, best, jacobian
