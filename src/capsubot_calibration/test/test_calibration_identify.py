"""Identification of model parameters from measured velocities (capsubot_calibration.identify), issues 12, 18.

Synthetic measurements made by the project's own model at parameter values
hidden from the fit, plus 1 % noise; the fit starts from Table 1 and must
recover mu and F0 within 3 %, the coil time constant and the force gradient
within 25 %, and predict held-out points within 3 %. (The acceptance tests
against independent integrators are in test_calibration_acceptance.py.)
"""
import math

import numpy as np
import pytest

from capsubot_calibration.identify import identify, predict
from capsubot_calibration.points import MeasuredPoints, PointsFileError, read_points_csv, write_points_csv
from capsubot_sim.model import ModelParams

HIDDEN = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
FIT = ['mu', 'F0', 'coil_time_constant', 'force_gradient']


def sweep_design(rng):
    """60 points as a lab would take them: duty sweeps at 60 and 110 ms, period sweeps at tau 0.3 and
    0.7 (30..150 ms), and 12 points spread over the rest."""
    period, duty = [], []
    for fixed in (0.06, 0.11):
        period += [fixed] * 11
        duty += list(np.linspace(0.1, 0.9, 11))
    for fixed in (0.3, 0.7):
        period += list(np.linspace(0.03, 0.15, 13))
        duty += [fixed] * 13
    period += list(rng.uniform(0.03, 0.15, 12))
    duty += list(rng.uniform(0.1, 0.9, 12))
    return np.array(period), np.array(duty)


def synthetic(params, period, duty, rng=None, noise=0.01):
    """Points of the model's V at (period, duty), 12 V, with `noise` relative noise (floor: a tenth of the
    largest |V|) and that noise as the stated uncertainty."""
    exact = MeasuredPoints(period, duty, np.full(period.size, 12.0), np.zeros(period.size),
                           np.full(period.size, np.nan), ('synthetic',) * period.size)
    velocity, usable, _ = predict(params, exact)
    assert usable.all()
    sigma = noise * np.maximum(np.abs(velocity), 0.1 * np.abs(velocity).max())
    measured = velocity if rng is None else velocity + sigma * rng.standard_normal(velocity.size)
    return MeasuredPoints(period, duty, exact.amplitude, measured, sigma, exact.origin), velocity


@pytest.fixture(scope='module')
def fitted():
    rng = np.random.default_rng(2024)
    period, duty = sweep_design(rng)
    points, _ = synthetic(HIDDEN, period, duty, rng)
    return points, identify(points, FIT, ModelParams(), jobs=2)


def test_identify_recovers_hidden_parameters_from_noisy_measurements(fitted):
    points, result = fitted
    assert result.verdict == 'identified' and result.converged, result.summary_text()
    assert result.values['mu'] == pytest.approx(HIDDEN.mu, rel=0.03)
    assert result.values['F0'] == pytest.approx(HIDDEN.F0, rel=0.03)
    assert result.values['coil_time_constant'] == pytest.approx(HIDDEN.coil_time_constant, rel=0.25)
    assert result.values['force_gradient'] == pytest.approx(HIDDEN.force_gradient, rel=0.25)
    # The intervals are honest: they contain the hidden values and are informative.
    for name in FIT:
        low, high = result.ci95[name]
        assert low <= getattr(HIDDEN, name) <= high, (name, result.ci95[name])
        assert high - low < 0.2 * abs(result.values[name])
    assert result.weighted and result.points == 60 and result.dof == 56
    assert 0.5 < result.chi2_reduced < 1.6  # the scatter is the stated 1 %
    assert result.residual_rms_mps < 0.02 * np.abs(points.velocity).max()


def test_the_identified_model_predicts_held_out_points_within_3_percent(fitted):
    _, result = fitted
    rng = np.random.default_rng(7)
    period = rng.uniform(0.03, 0.15, 20)
    duty = rng.uniform(0.1, 0.9, 20)
    # Only where the truth has a valid motion (one point swings the core to -42 mm, where the linear
    # force law 1 + 25 xi reverses): no lab measures a robot outside its model's validity.
    blank = MeasuredPoints(period, duty, np.full(20, 12.0), np.zeros(20), np.full(20, np.nan), ('synthetic',) * 20)
    _, valid, _ = predict(HIDDEN, blank)
    assert np.count_nonzero(valid) >= 18
    held_out, truth = synthetic(HIDDEN, period[valid], duty[valid])
    predicted, usable, _ = predict(result.params, held_out)
    assert usable.all()
    scale = np.maximum(np.abs(truth), 0.1 * np.abs(truth).max())  # relative, a tenth of the largest near zeros
    assert np.max(np.abs(predicted - truth) / scale) <= 0.03
    # Table 1 (where the fit started) does not: the prototype differs from it.
    table1, _, _ = predict(ModelParams(), held_out)
    assert np.max(np.abs(table1 - truth) / scale) > 0.3


def test_the_report_lists_values_intervals_correlations_and_the_model(fitted):
    _, result = fitted
    record = result.as_dict()
    assert set(record['parameters']) == set(FIT) and record['points'] == 60
    assert all(low < record['parameters'][name] < high for name, (low, high) in record['ci95'].items())
    assert record['correlations']['mu']['mu'] == pytest.approx(1.0)
    assert record['correlations']['F0']['mu'] == pytest.approx(record['correlations']['mu']['F0'])
    assert record['model']['force_exponent'] == 1.0 and record['model']['M'] == 0.193  # fixed ones kept
    assert record['fixed']['M'] == 0.193 and 'mu' not in record['fixed']
    assert record['model']['mu'] == result.values['mu'] == result.params.mu  # the fitted model, whole
    assert record['residual_rms_mps'] == result.residual_rms_mps and record['verdict'] == 'identified'
    assert record['evaluations'] <= record['max_evaluations'] and record['design_points'] > 0
    text = result.summary_text()
    assert 'coil_time_constant' in text and '95 % CI' in text and 'NOT DETERMINED' not in text
    assert text.splitlines()[1].startswith('verdict: identified')


def test_parameters_the_data_cannot_tell_apart_are_reported_not_returned():
    # N = mu (M + m) g: the velocities depend on mu and g only through their product.
    rng = np.random.default_rng(3)
    period = np.repeat([0.06, 0.12], 6)
    duty = np.tile(np.linspace(0.15, 0.85, 6), 2)
    model = ModelParams(mu=0.33)
    points, _ = synthetic(model, period, duty, rng)
    result = identify(points, ['mu', 'g', 'F0'], jobs=1)
    assert result.verdict == 'not_identifiable' and set(result.not_identifiable) == {'mu', 'g'}
    assert 'combination of it with g' in result.not_identifiable['mu']
    assert 'F0' not in result.not_identifiable
    assert result.values['F0'] == pytest.approx(1.25, rel=0.03)
    record = result.as_dict()
    assert record['parameters']['mu'] is None and record['parameters']['g'] is None
    assert record['parameters']['F0'] == pytest.approx(result.values['F0'])
    # The fitted model is the one the statistics describe: its mu g is what the data determine.
    fitted = result.params
    assert (fitted.mu, fitted.g) == (result.values['mu'], result.values['g'])
    assert fitted.mu * fitted.g == pytest.approx(0.33 * 9.81, rel=0.03)
    # No interval leaves the physical range, however loosely the data hold a parameter.
    assert result.ci95['mu'][0] > 0.0 and result.ci95['g'][0] > 0.0
    assert 'NOT DETERMINED' in result.summary_text()


def test_a_parameter_the_velocities_do_not_depend_on_is_not_identifiable():
    rng = np.random.default_rng(4)
    points, _ = synthetic(ModelParams(), np.repeat([0.06, 0.12], 5), np.tile(np.linspace(0.2, 0.8, 5), 2), rng)
    # Without coil lag or force gradient the force exponent only rescales F0 at the nominal voltage, where
    # 1**n = 1: nothing depends on it.
    result = identify(points, ['mu', 'force_exponent'])
    assert 'force_exponent' in result.not_identifiable
    assert 'mu' not in result.not_identifiable


def test_bad_fits_are_refused_with_the_reason():
    points, _ = synthetic(ModelParams(), np.array([0.06, 0.07]), np.array([0.3, 0.4]))
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['friction'\]"):
        identify(points, ['friction'])
    with pytest.raises(ValueError, match='2 point\\(s\\) cannot determine 2 parameter'):
        identify(points, ['mu', 'F0'])
    with pytest.raises(ValueError, match='named twice'):
        identify(points, ['mu', 'mu'])


def test_points_tables_round_trip_and_bad_tables_name_the_line(tmp_path):
    points, _ = synthetic(ModelParams(), np.array([0.06, 0.07, 0.08]), np.array([0.3, 0.4, 0.5]))
    path = write_points_csv(tmp_path / 'points.csv', points)
    again = read_points_csv(path)
    np.testing.assert_array_equal(again.velocity, points.velocity)
    np.testing.assert_array_equal(again.uncertainty, points.uncertainty)
    assert again.origin == ('points.csv:2', 'points.csv:3', 'points.csv:4')
    plain = tmp_path / 'plain.csv'
    plain.write_text('duty,period_s,velocity_mps,amplitude_v,comment\n0.3,0.06,0.01,12,first\n0.5,0.06,0,12,\n')
    table = read_points_csv(plain)
    assert table.period.tolist() == [0.06, 0.06] and np.isnan(table.uncertainty).all()
    assert not table.has_uncertainties
    cases = [
        ('period_s,duty,velocity_mps\n0.06,0.3,0.01\n', r"missing column\(s\) \['amplitude_v'\]"),
        ('period_s,duty,amplitude_v,velocity_mps\n0.06,0.3,12,fast\n', r'bad.csv:2: column velocity_mps: not a'),
        ('period_s,duty,amplitude_v,velocity_mps\n0.06,1.3,12,0.01\n', r'duty must be in the open interval'),
        ('period_s,duty,amplitude_v,velocity_mps,velocity_uncertainty_mps\n0.06,0.3,12,0.01,0\n',
         r'uncertainty must be > 0 m/s'),
        ('period_s,duty,amplitude_v,velocity_mps\n', 'no points'),
    ]
    for text, message in cases:
        bad = tmp_path / 'bad.csv'
        bad.write_text(text)
        with pytest.raises(PointsFileError, match=message):
            read_points_csv(bad)
    with pytest.raises(PointsFileError, match='no such points file'):
        read_points_csv(tmp_path / 'none.csv')
    assert math.isnan(MeasuredPoints.concatenate([]).velocity.sum()) or len(MeasuredPoints.concatenate([])) == 0
