"""Acceptance of the identification (issue 18) on sweeps nobody here fitted the code to.

The sweeps (data/lab_sweeps, written by lab_sweeps.py) come from integrators
that are not the project's engines: fixed_step.py for five truths across the
family's bounds (ideal; coil lags of 2.5 to 10 ms with negative and positive
force gradients; end stops; the gap law with back-EMF) and one for a truth
outside it (quadratic drag besides Coulomb friction), each a lab's x_t / t
with 1 % noise, 12 points held out. From the Table 1 start and from a random
start, the fit must recover every parameter it says the data determine within
its 95 % interval and predict the held-out points within 3 % (of a tenth of
the largest |V| near zeros), with the exit code of its verdict; the drag truth
must be reported as not explained.

The default suite runs the issue's case (a 4 ms lag, a gradient of -40 1/m)
and the drag truth; the whole matrix is marked identification_matrix (minutes).
"""
import argparse
import json

import numpy as np
import pytest

import lab_sweeps
from capsubot_calibration import cli, fit_verdict
from capsubot_calibration.identify import identify, predict
from capsubot_sim.model import ModelParams, load_model_file

FIT_SETS = {
    'ideal': ('mu', 'F0', 'coil_time_constant', 'force_gradient'),
    'lag_negative_gradient': ('mu', 'F0', 'coil_time_constant', 'force_gradient'),
    'lag_positive_gradient': ('mu', 'F0', 'coil_time_constant', 'force_gradient'),
    'stops': ('mu', 'F0', 'coil_time_constant', 'force_gradient', 'stop_backward', 'stop_forward', 'restitution'),
    'gap_law': ('mu', 'F0', 'coil_time_constant', 'air_gap', 'stop_forward', 'stop_backward', 'restitution',
                'inductance_gap_share'),
}
EXIT_CODES = {fit_verdict.IDENTIFIED: 0, fit_verdict.NOT_EXPLAINED: 1, fit_verdict.NOT_IDENTIFIABLE: 3}


def random_start(name: str, fit, seed: int) -> ModelParams:
    """A start drawn at random within typical ranges of the fitted parameters (SI)."""
    rng = np.random.default_rng(seed)
    values = {'mu': rng.uniform(0.15, 0.45), 'F0': rng.uniform(0.8, 1.8), 'coil_time_constant': rng.uniform(1e-3, 8e-3)}
    if 'force_gradient' in fit:
        values['force_gradient'] = rng.uniform(-30.0, 30.0)
    if 'stop_backward' in fit:
        values.update(stop_backward=rng.uniform(2e-3, 8e-3), stop_forward=rng.uniform(2e-3, 8e-3),
                      restitution=rng.uniform(0.2, 0.8))
    if 'air_gap' in fit:
        values.update(air_gap=values['stop_forward'] + rng.uniform(2e-3, 8e-3),
                      inductance_gap_share=rng.uniform(0.1, 0.6))
    return ModelParams(**values)


def check_fit(name: str, record: dict, held_out, exact) -> None:
    """Every determined parameter's truth within its 95 % interval; held-out points within 3 % (record:
    Identification.as_dict(), or the JSON of `capsubot identify --json`)."""
    truth = lab_sweeps.truth_params(name)
    assert record['verdict'] != fit_verdict.NOT_EXPLAINED, record
    for parameter, (low, high) in record['ci95'].items():
        if parameter not in record['not_identifiable']:
            assert low <= getattr(truth, parameter) <= high, (parameter, low, high, record)
    predicted, usable, _ = predict(ModelParams.from_dict(record['model']), held_out)
    assert usable.all()
    scale = np.maximum(np.abs(exact), 0.1 * np.abs(exact).max())
    assert np.max(np.abs(predicted - exact) / scale) <= 0.03


def run_cli(*argv) -> int:
    parser = argparse.ArgumentParser(prog='capsubot')
    cli.add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_the_sweeps_are_what_the_independent_integrators_give():
    for name, rows in (('stops', (2, 20)), ('quadratic_drag', (5,))):
        fit, _, _, truth = lab_sweeps.read_sweep(name)
        records = np.genfromtxt(lab_sweeps.DATA / f'{name}.csv', delimiter=',', names=True, dtype=None,
                                encoding='utf-8')
        for row in rows:
            velocity, _, steady = lab_sweeps.long_run_velocity(name, truth, float(records['period_s'][row]),
                                                               float(records['duty'][row]))
            assert steady and velocity == pytest.approx(float(records['exact_velocity_mps'][row]), rel=1e-12)
    # The family's truths agree with the project's model to the integrators' accuracy; the drag truth not.
    _, held_out, exact, truth = lab_sweeps.read_sweep('lag_positive_gradient')
    model, _, _ = predict(truth, held_out)
    assert np.max(np.abs(model - exact)) <= 1e-6 * np.abs(exact).max()
    _, held_out, exact, truth = lab_sweeps.read_sweep('quadratic_drag')
    model, _, _ = predict(truth, held_out)
    assert np.max(np.abs(model - exact)) > 0.1 * np.abs(exact).max()


def test_the_issues_lag_and_negative_gradient_are_identified_from_table_1(tmp_path, capsys):
    fit, held_out, exact, _ = lab_sweeps.read_sweep('lag_negative_gradient')
    table = tmp_path / 'sweep.csv'
    from capsubot_calibration.points import write_points_csv
    write_points_csv(table, fit)
    code = run_cli('identify', '--points', str(table), '--fit', ','.join(FIT_SETS['lag_negative_gradient']),
                   '--jobs', '2', '--json', '--out', str(tmp_path / 'robot.yaml'))
    record = json.loads(capsys.readouterr().out)
    assert record['verdict'] == fit_verdict.IDENTIFIED and code == 0, record
    check_fit('lag_negative_gradient', record, held_out, exact)
    assert ModelParams.from_dict(record['model']) == load_model_file(tmp_path / 'robot.yaml')


def test_a_truth_outside_the_family_is_reported_as_not_explained(tmp_path, capsys):
    fit, _, _, _ = lab_sweeps.read_sweep('quadratic_drag')
    from capsubot_calibration.points import write_points_csv
    table = write_points_csv(tmp_path / 'drag.csv', fit)
    code = run_cli('identify', '--points', str(table), '--fit', 'mu,F0,coil_time_constant,force_gradient',
                   '--jobs', '2', '--max-evaluations', '400')
    text = capsys.readouterr().out
    assert code == 1 and 'THE MODEL DOES NOT EXPLAIN THESE DATA' in text and 'the points that miss most' in text
    assert 'NOT DETERMINED' not in text  # the verdict does not blame the data


@pytest.mark.identification_matrix
@pytest.mark.timeout(3600)
@pytest.mark.parametrize('start', ['table1', 'random'])
@pytest.mark.parametrize('name', sorted(FIT_SETS))
def test_every_truth_is_identified_from_table_1_and_from_a_random_start(name, start):
    fit, held_out, exact, _ = lab_sweeps.read_sweep(name)
    params = ModelParams() if start == 'table1' else random_start(name, FIT_SETS[name], seed=len(name))
    result = identify(fit, FIT_SETS[name], params, jobs=2, max_evaluations=1500)
    check_fit(name, result.as_dict(), held_out, exact)
    assert EXIT_CODES[result.verdict] in (0, 3)


@pytest.mark.identification_matrix
@pytest.mark.timeout(3600)
@pytest.mark.parametrize('name', sorted(FIT_SETS))
def test_fit_auto_chooses_what_every_truth_determines(name):
    fit, held_out, exact, _ = lab_sweeps.read_sweep(name)
    candidates = tuple(dict.fromkeys(FIT_SETS[name] + ('force_exponent',)))
    result = identify(fit, 'auto', ModelParams(), jobs=2, max_evaluations=3000, candidates=candidates)
    assert result.verdict == fit_verdict.IDENTIFIED, result.summary_text()
    check_fit(name, result.as_dict(), held_out, exact)


@pytest.mark.identification_matrix
@pytest.mark.timeout(3600)
def test_a_truth_outside_the_family_is_not_explained_from_any_start():
    fit, _, _, _ = lab_sweeps.read_sweep('quadratic_drag')
    for start in (ModelParams(), random_start('quadratic_drag', FIT_SETS['lag_positive_gradient'], 7)):
        result = identify(fit, FIT_SETS['lag_positive_gradient'], start, jobs=2, max_evaluations=1500)
        assert result.verdict == fit_verdict.NOT_EXPLAINED and not result.not_identifiable
    auto = identify(fit, 'auto', ModelParams(), jobs=2, max_evaluations=3000)
    assert auto.verdict == fit_verdict.NOT_EXPLAINED
