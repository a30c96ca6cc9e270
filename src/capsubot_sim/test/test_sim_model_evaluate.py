"""Model evaluation that never returns nothing (issue 18): converged, averaged or infeasible with a reason.

Where no T-periodic steady state converges the model's prediction is the
long-run average over whole periods, x_t / t as the lab measures it; it is
checked against the same average from the independent fixed-step integrator
(fixed_step.py). A motion that diverges or leaves the model's validity is
infeasible, never 'converged' and never a number standing in for a velocity.
"""
import json
import math
import shutil
import subprocess

import numpy as np
import pytest

import fixed_step
from capsubot_sim.model import ModelParams, evaluate, evaluate_grid, save_model_file, steady_state, steady_state_grid

# The example: a coil lag of a few ms and a negative force gradient of tens of 1/m.
LAG_NEGATIVE_GRADIENT = ModelParams(coil_time_constant=0.004, force_gradient=-40.0)
# The prototype-like model of the benchmarks (a positive gradient).
PROTOTYPE = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
STOPS = ModelParams(stop_backward=0.002, stop_forward=0.003, restitution=0.6)


def _long_run(params, period, duty, transient, periods, block=30):
    """x_t / t of the fixed-step integrator over `periods` whole periods after `transient` from rest,
    and the standard error of that average from its blocks of `block` periods."""
    _, distances = fixed_step.pwm_periods(params, period, duty, transient + periods)
    kept = distances[transient:]
    blocks = kept.reshape(-1, block).sum(axis=1) / (block * period)
    return kept.sum() / (periods * period), blocks.std(ddof=1) / math.sqrt(blocks.size)


def test_a_cycle_of_two_periods_is_averaged_and_equals_the_long_run_x_over_t():
    """T = 50 ms, tau = 0.4: the motion settles on a cycle of two periods, no T-periodic steady state
    exists; the long-run average is the cycle's mean (-1.87196 mm/s, the issue's value)."""
    plain = steady_state(LAG_NEGATIVE_GRADIENT, 0.05, 0.4)
    assert not plain.converged and plain.method == 'period-2' and plain.status == 'unsolved'
    result = evaluate(LAG_NEGATIVE_GRADIENT, 0.05, 0.4)
    assert result.status == 'averaged' and result.usable and result.reason == ''
    assert result.velocity == pytest.approx(-1.87196e-3, abs=5e-9)
    assert result.velocity_spread == 0.0
    measured, _ = _long_run(LAG_NEGATIVE_GRADIENT, 0.05, 0.4, transient=400, periods=600)
    assert result.velocity == pytest.approx(measured, rel=1e-7)


def test_a_motion_that_never_repeats_is_averaged_within_its_spread_of_the_long_run_x_over_t():
    """The core hits both stops, once or twice a period, never in the same way: the averages of
    blocks of 30 periods scatter by about 5 %; two independent long runs agree within their errors."""
    result = evaluate(STOPS, 0.06, 0.3)
    assert result.status == 'averaged' and result.method == 'none'
    assert 0.01 < result.velocity_spread / result.velocity < 0.2
    assert 1.0 < result.impacts < 2.0  # per period, on average
    standard_error = result.velocity_spread / math.sqrt(20)  # the default 20 blocks
    measured, measured_error = _long_run(STOPS, 0.06, 0.3, transient=100, periods=900)
    assert abs(result.velocity - measured) <= 4.0 * math.hypot(standard_error, measured_error)


def test_a_diverging_motion_is_infeasible_never_a_number():
    result = evaluate(LAG_NEGATIVE_GRADIENT, 0.088, 0.227)
    assert (result.status, result.reason, result.converged) == ('infeasible', 'diverged', False)
    assert math.isnan(result.velocity) and result.infeasibility == math.inf and not result.usable
    assert 'diverged' in result.explain(LAG_NEGATIVE_GRADIENT)


def test_an_orbit_beyond_the_force_law_is_infeasible_though_it_converges():
    # The parametric resonance of the prototype-like model: an orbit with metres of core travel.
    result = evaluate(PROTOTYPE, 0.185, 49 / 185)
    assert result.converged and result.status == 'infeasible' and result.reason == 'force_reversal'
    weakest = 1.0 + PROTOTYPE.force_gradient * result.xi_min
    assert weakest <= 0.0 and result.infeasibility == pytest.approx(-weakest, rel=1e-12)
    assert 'force law reverses' in result.explain(PROTOTYPE)


def test_a_core_excursion_beyond_the_bound_is_infeasible_on_a_side_without_a_stop():
    near_resonance = (0.091, 0.5)  # Table 1: the core swings +-0.6 m
    assert evaluate(ModelParams(), *near_resonance).status == 'converged'  # within the default 1 m
    tight = evaluate(ModelParams(), *near_resonance, excursion_limit=0.1)
    assert (tight.status, tight.reason) == ('infeasible', 'excursion') and tight.converged
    assert tight.infeasibility == pytest.approx(max(tight.xi_max, -tight.xi_min) / 0.1 - 1.0, rel=1e-12)
    bounded = evaluate(ModelParams(stop_backward=0.02, stop_forward=0.02), *near_resonance, excursion_limit=0.01)
    assert bounded.status == 'converged' and bounded.stop_hit  # the stops bound it on both sides


def test_the_extremes_of_the_core_are_exact_for_the_closed_form():
    result = evaluate(ModelParams(), 0.06, 0.3)
    assert result.status == 'converged' and not result.stop_hit
    from capsubot_sim.model import propagate_piecewise
    on = 0.3 * 0.06
    _, samples = propagate_piecewise(ModelParams(), result.orbit, [1.25, 0.0], [on, 0.06 - on],
                                     np.linspace(0.0, 0.06, 60001))
    assert samples.xi.min() >= result.xi_min and samples.xi.max() <= result.xi_max
    assert samples.xi.max() == pytest.approx(result.xi_max, abs=1e-9) and samples.xi.min() == pytest.approx(
        result.xi_min, abs=1e-9)


def test_evaluation_of_a_grid_agrees_with_single_points_and_leaves_none_unknown():
    periods = np.array([0.05, 0.05, 0.06, 0.088, 0.185, 0.07])
    duties = np.array([0.4, 0.3, 0.3, 0.227, 49 / 185, 0.5])
    for params in (LAG_NEGATIVE_GRADIENT, PROTOTYPE):
        grid = evaluate_grid(params, periods, duties)
        assert set(grid.status) <= {'converged', 'averaged', 'infeasible'}
        assert np.all(np.isfinite(grid.velocity[grid.usable]))
        for i in range(periods.size):
            single = evaluate(params, periods[i], duties[i])
            assert grid.status[i] == single.status and grid.reason[i] == single.reason
            if single.usable:
                assert grid.velocity[i] == pytest.approx(single.velocity, rel=1e-8, abs=1e-12)
        plain = steady_state_grid(params, periods, duties)
        assert np.array_equal(plain.converged, grid.converged)
        assert set(plain.status[~plain.converged]) <= {'unsolved', 'infeasible'}


def test_the_table_1_model_evaluates_as_its_steady_states():
    periods = np.repeat([0.03, 0.06, 0.1, 0.15], 3)
    duties = np.tile([0.2, 0.5, 0.7], 4)
    plain = steady_state_grid(ModelParams(), periods, duties)
    evaluated = evaluate_grid(ModelParams(), periods, duties)
    assert np.all(evaluated.status == 'converged')
    assert np.array_equal(plain.velocity, evaluated.velocity)


def _capsubot(*args):
    executable = shutil.which('capsubot')
    assert executable, 'capsubot is not on PATH (source env.sh first)'
    return subprocess.run([executable, *args], capture_output=True, text=True, timeout=120)


def test_velocity_json_reports_the_status_the_excursion_and_the_stops(tmp_path):
    averaged = save_model_file(tmp_path / 'lag.yaml', LAG_NEGATIVE_GRADIENT)
    run = _capsubot('velocity', '--period', '0.05', '--duty', '0.4', '--model', str(averaged), '--json')
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert (result['status'], result['converged'], result['stop_hit']) == ('averaged', False, False)
    assert result['velocity_mps'] == pytest.approx(-1.87196e-3, abs=5e-9)
    assert 0.0 < result['xi_min_m'] < result['xi_max_m'] < 0.01
    stops = save_model_file(tmp_path / 'stops.yaml', STOPS)
    run = _capsubot('velocity', '--period', '0.15', '--duty', '0.5', '--model', str(stops), '--json')
    result = json.loads(run.stdout)
    assert result['status'] == 'converged' and result['stop_hit'] and result['impacts_per_period'] >= 1
    assert result['xi_max_m'] == STOPS.stop_forward and result['contact_fraction'] > 0.0
    run = _capsubot('velocity', '--period', '0.088', '--duty', '0.227', '--model', str(averaged), '--json')
    assert run.returncode == 1
    result = json.loads(run.stdout)
    assert (result['status'], result['reason'], result['velocity_mps']) == ('infeasible', 'diverged', None)
    text = _capsubot('velocity', '--period', '0.05', '--duty', '0.4', '--model', str(averaged))
    assert text.returncode == 0 and 'averaged' in text.stdout and 'stop hit: no' in text.stdout
