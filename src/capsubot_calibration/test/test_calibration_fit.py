"""The identification's parts (issue 18): bounded coordinates, the objective and its budget, the verdict
in its order, `--fit auto` and the command line's exit codes and model file.

Small point sets made by the project's own model (the acceptance against
independent integrators is test_calibration_acceptance.py).
"""
import argparse
import json
import math

import numpy as np
import pytest

from capsubot_calibration import cli, fit_objective
from capsubot_calibration.fit_objective import EvaluationOptions, predict_points, weighted_residuals
from capsubot_calibration.fit_search import SearchSettings
from capsubot_calibration.fit_space import FitSpace, parse_range
from capsubot_calibration.identify import identify, predict
from capsubot_calibration.points import MeasuredPoints, write_points_csv
from capsubot_sim.model import ModelParams, load_model_file
from capsubot_sim.model.params import FIELDS


def points_of(params, period, duty, rng=None, noise=0.01, uncertainties=True):
    blank = MeasuredPoints(period, duty, np.full(period.size, 12.0), np.zeros(period.size),
                           np.full(period.size, np.nan), tuple(f'p{i}' for i in range(period.size)))
    velocity, usable, _ = predict(params, blank)
    assert usable.all()
    sigma = noise * np.maximum(np.abs(velocity), 0.1 * np.abs(velocity).max())
    measured = velocity if rng is None else velocity + sigma * rng.standard_normal(velocity.size)
    return MeasuredPoints(period, duty, blank.amplitude, measured, sigma if uncertainties else np.full(period.size,
                                                                                                       np.nan),
                          blank.origin)


SWEEP = (np.repeat([0.05, 0.07, 0.11], 6), np.tile(np.linspace(0.15, 0.85, 6), 3))


def test_every_point_of_the_coordinate_box_is_a_valid_model_and_maps_back():
    names = ('mu', 'F0', 'coil_time_constant', 'stop_backward', 'stop_forward', 'restitution', 'air_gap',
             'inductance_gap_share', 'force_exponent')
    space = FitSpace(names, ModelParams())
    rng = np.random.default_rng(1)
    for _ in range(300):
        u = space.lower + (space.upper - space.lower) * rng.uniform(size=len(names))
        model = space.model(u)  # never raises: the gap always lies beyond the forward stop
        assert 0.0 < model.stop_forward < model.air_gap and 0.0 < model.restitution < 1.0
        np.testing.assert_allclose(space.internal(model), space.clip(u), rtol=1e-9, atol=1e-9)
    # A fitted stop under a fixed gap is its fraction of that gap.
    gap = FitSpace(('stop_forward',), ModelParams(air_gap=0.01, stop_forward=0.004))
    assert gap.coordinates[0].kind == 'gap fraction'
    assert all(0.0 < gap.model(np.array([u])).stop_forward < 0.01 for u in (-30.0, 0.0, 30.0))
    # Switched-off extensions start switched on, inside their domain.
    assert space.model(space.internal(ModelParams())).coil_time_constant == pytest.approx(1.5e-3)


def test_combinations_the_family_does_not_have_are_refused_with_the_reason():
    with pytest.raises(ValueError, match='alternative force laws'):
        FitSpace(('air_gap', 'force_gradient'), ModelParams(stop_forward=0.003))
    with pytest.raises(ValueError, match='forward stop short of the gap'):
        FitSpace(('air_gap',), ModelParams())
    with pytest.raises(ValueError, match='needs the air gap'):
        FitSpace(('inductance_gap_share',), ModelParams())
    with pytest.raises(ValueError, match='which --fit does not fit'):
        FitSpace(('mu',), ModelParams(), {'F0': (1.0, 2.0)})
    with pytest.raises(ValueError, match='outside what mu can be'):
        FitSpace(('mu',), ModelParams(), {'mu': (-1.0, 2.0)})
    assert parse_range('F0=1.0:1.6') == ('F0', (1.0, 1.6))
    for text, message in (('F0', 'expected NAME=LOW:HIGH'), ('x=1:2', 'unknown parameter'),
                          ('F0=a:2', 'must be numbers'), ('F0=2:1', 'LOW < HIGH')):
        with pytest.raises(ValueError, match=message):
            parse_range(text)


def test_infeasible_points_get_a_finite_penalty_never_their_velocity():
    # Table 1 near resonance: the core swings beyond 0.1 m, an excursion the model does not cover.
    points = MeasuredPoints([0.06, 0.091], [0.3, 0.5], [12.0, 12.0], [-0.0106, 0.001], [1e-4, 1e-4], ('a', 'b'))
    prediction = predict_points(ModelParams(), points, EvaluationOptions(excursion_limit=0.1))
    assert list(prediction.status) == ['converged', 'infeasible'] and math.isnan(prediction.velocity[1])
    residuals = weighted_residuals(points, prediction, EvaluationOptions())
    assert np.all(np.isfinite(residuals))
    assert residuals[0] == pytest.approx((prediction.velocity[0] + 0.0106) / 1e-4)
    # The penalty grows from the invalid motion's own residual with how far beyond the bound it is.
    own = (prediction.invalid_velocity[1] - 0.001) / 1e-4
    penalty = fit_objective.PENALTY_FACTOR * 0.0106 / 1e-4 * prediction.infeasibility[1]
    assert abs(residuals[1]) == pytest.approx(abs(own) + penalty, rel=1e-9) and penalty > 0.0


def test_max_evaluations_bounds_every_model_evaluation_of_every_stage(monkeypatch):
    points = points_of(ModelParams(mu=0.3, F0=1.3), *SWEEP, np.random.default_rng(2))
    calls = []
    real = fit_objective.predict_points

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(fit_objective, 'predict_points', counted)
    result = identify(points, ['mu', 'F0', 'coil_time_constant'], jobs=1, max_evaluations=40)
    assert len(calls) == result.evaluations <= 40
    assert result.design_points > 0 and result.budget_exhausted
    with pytest.raises(ValueError, match='too small'):
        identify(points, ['mu', 'F0', 'coil_time_constant'], max_evaluations=5)


def test_intervals_stay_in_the_physical_range_and_a_lag_the_data_do_not_show_is_not_determined():
    # The ideal solenoid: no coil lag in the data, so its fitted value and interval mean nothing, but the
    # interval is a time constant's (>= 0), not [-0.18, 0.19] s.
    points = points_of(ModelParams(mu=0.31), *SWEEP, np.random.default_rng(3))
    result = identify(points, ['mu', 'coil_time_constant'], jobs=1, settings=SearchSettings(design_points=8))
    assert result.verdict == 'not_identifiable' and 'coil_time_constant' in result.not_identifiable
    low, high = result.ci95['coil_time_constant']
    assert 0.0 < low <= result.values['coil_time_constant'] <= high <= 1.0
    assert result.values['mu'] == pytest.approx(0.31, rel=0.02)


def test_a_model_that_does_not_explain_the_data_says_so_first_and_names_the_worst_points():
    # Measured with a coil lag and a force gradient; fitted without them: chi2/dof far above 1. The
    # verdict is that, not that the data fail to determine a parameter.
    truth = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.004, force_gradient=30.0)
    points = points_of(truth, *SWEEP, np.random.default_rng(4))
    result = identify(points, ['mu', 'F0'], jobs=1)
    assert result.verdict == 'not_explained' and result.chi2_reduced > 10.0 and not result.not_identifiable
    worst = result.statistics.worst_points
    assert len(worst) == 5 and abs(worst[0]['normalised_residual']) >= abs(worst[-1]['normalised_residual'])
    assert worst[0]['origin'] in points.origin
    text = result.summary_text()
    assert 'THE MODEL DOES NOT EXPLAIN THESE DATA' in text and 'the points that miss most' in text
    assert worst[0]['origin'] in text


def test_without_uncertainties_the_scatter_of_repeats_judges_the_fit():
    truth = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.004, force_gradient=30.0)
    period, duty = np.tile(SWEEP[0], 2), np.tile(SWEEP[1], 2)  # every point twice
    rng = np.random.default_rng(5)
    points = points_of(truth, period, duty, rng, uncertainties=False)
    wrong = identify(points, ['mu', 'F0'], jobs=1)
    assert wrong.verdict == 'not_explained' and 'lack of fit' in wrong.statistics.quality_text
    right = identify(points, ['mu', 'F0', 'coil_time_constant', 'force_gradient'], jobs=1)
    assert right.verdict == 'identified', right.summary_text()
    single = points_of(truth, *SWEEP, rng, uncertainties=False)
    unjudged = identify(single, ['mu', 'F0', 'coil_time_constant', 'force_gradient'], jobs=1)
    assert unjudged.statistics.quality == 'unverified' and 'cannot be judged' in unjudged.summary_text()


def test_fit_auto_chooses_the_parameters_the_data_determine():
    truth = ModelParams(mu=0.24, F0=1.4, coil_time_constant=0.003)
    points = points_of(truth, *SWEEP, np.random.default_rng(6))
    result = identify(points, 'auto', jobs=1, candidates=['mu', 'F0', 'coil_time_constant', 'force_gradient'])
    assert result.verdict == 'identified', result.summary_text()
    assert set(result.fitted) == {'mu', 'F0', 'coil_time_constant'}
    assert result.selection[0]['added'] is None and not result.selection[-1]['accepted']
    for name in result.fitted:
        low, high = result.ci95[name]
        assert low <= getattr(truth, name) <= high, (name, result.ci95[name])


def _run(*argv) -> int:
    parser = argparse.ArgumentParser(prog='capsubot')
    cli.add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_the_command_writes_exactly_the_fitted_model_and_exits_by_the_verdict(tmp_path, capsys):
    truth = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.004, force_gradient=30.0)
    table = write_points_csv(tmp_path / 'points.csv', points_of(truth, *SWEEP, np.random.default_rng(7)))
    out = tmp_path / 'robot.yaml'
    assert _run('identify', '--points', str(table), '--fit', 'mu,F0', '--out', str(out), '--jobs', '1',
                '--json') == 1
    record = json.loads(capsys.readouterr().out)
    assert record['verdict'] == 'not_explained'
    written = load_model_file(out)
    assert written.mu == record['fitted_values']['mu'] and written.F0 == record['fitted_values']['F0']
    assert written.as_dict() == record['model']  # the fitted model, never a mix with the start
    import yaml
    section = yaml.safe_load(out.read_text())['identification']
    assert section['verdict'] == 'not_explained' and section['fitted'] == ['mu', 'F0']
    assert set(section['fixed']) == set(FIELDS) - {'mu', 'F0'} and section['fixed']['M'] == 0.193
    assert _run('identify', '--points', str(table), '--fit', 'mu,F0,coil_time_constant,force_gradient',
                '--jobs', '1', '--max-evaluations', '300') == 0
    assert 'verdict: identified' in capsys.readouterr().out
    assert _run('identify', '--points', str(table), '--fit', 'mu,F0,coil_time_constant,force_gradient,g',
                '--jobs', '1', '--design-points', '0') == 3
    assert 'NOT DETERMINED' in capsys.readouterr().out
    assert _run('identify', '--points', str(table), '--fit', 'mu', '--range', 'F0=1:2') == 2
    assert 'which --fit does not fit' in capsys.readouterr().err
    assert _run('identify', '--points', str(table), '--fit', 'mu', '--candidates', 'F0') == 2
    assert 'only with --fit auto' in capsys.readouterr().err
