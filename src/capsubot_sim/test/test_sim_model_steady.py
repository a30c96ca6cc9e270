"""Steady states: symmetry (9), energy balance, solve_ivp agreement, Fig. 3 sign changes, honesty."""
import math

import numpy as np
import pytest

from capsubot_sim import paper
from capsubot_sim.model import (
    ModelParams,
    propagate,
    propagate_piecewise,
    pwm_grid,
    steady_state,
    steady_state_grid,
    steady_state_piecewise,
)
from capsubot_sim.model.reference import reference_steady_state

PARAMS = ModelParams()
TWO_PI = 2.0 * math.pi


def period_of(omega_t_2pi):
    return omega_t_2pi * PARAMS.natural_period


def test_symmetry_v_tau_equals_minus_v_one_minus_tau_on_a_grid():
    # Periods keep 0.025 * 2 pi from the resonances at 2 pi and 4 pi, where the orbit's amplitude
    # (and with it the roundoff in V, a small difference of large excursions) diverges.
    omega_t_2pi = np.arange(0.325, 2.4, 0.05)
    duties = np.round(np.arange(0.02, 0.5, 0.02), 12)
    periods = np.repeat(period_of(omega_t_2pi), duties.size)
    tau = np.tile(duties, omega_t_2pi.size)
    forward = steady_state_grid(PARAMS, periods, tau)
    mirrored = steady_state_grid(PARAMS, periods, 1.0 - tau)
    assert forward.converged.all() and mirrored.converged.all()
    magnitude = np.maximum(np.abs(forward.velocity), np.abs(mirrored.velocity))
    # Relative 1e-9; the absolute floor covers orbits on which the housing never moves (V ~ 0).
    bound = 1e-9 * magnitude + 1e-13 * PARAMS.velocity_scale
    assert np.all(np.abs(forward.velocity + mirrored.velocity) <= bound)
    assert np.max(np.abs(forward.velocity)) > 0.01 * PARAMS.velocity_scale  # not trivially zero


@pytest.mark.parametrize('omega_t_2pi', [0.4, 0.66, 0.93, 1.1, 1.6, 2.2])
def test_velocity_at_half_duty_is_zero(omega_t_2pi):
    result = steady_state(PARAMS, period_of(omega_t_2pi), 0.5)
    assert result.converged
    assert abs(result.velocity_dimensionless) < 1e-12


@pytest.mark.parametrize('omega_t_2pi, duty', [(0.66, 0.3), (1.1, 0.3), (0.5, 0.8), (1.5, 0.2), (2.2, 0.6)])
def test_energy_balance_solenoid_work_equals_friction_work(omega_t_2pi, duty):
    period = period_of(omega_t_2pi)
    result = steady_state(PARAMS, period, duty)
    assert result.converged
    assert result.friction_work > 0.0
    assert result.solenoid_work == pytest.approx(result.friction_work, rel=1e-9)
    # Independently: F0 [xi(tau T) - xi(0)] from propagating the orbit, N int |x_dot| dt from samples.
    on_state, _ = propagate(PARAMS, result.orbit, PARAMS.F0, duty * period)
    times = np.linspace(0.0, period, 200001)
    _, samples = propagate_piecewise(PARAMS, result.orbit, [PARAMS.F0, 0.0], [duty * period, (1 - duty) * period],
                                     times)
    speed = np.abs(samples.x_dot)
    friction_work = PARAMS.N * float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(times)))
    assert PARAMS.F0 * (on_state.xi - result.orbit.xi) == pytest.approx(friction_work, rel=1e-6)
    assert result.on_time == pytest.approx(duty * period, rel=1e-14)
    assert result.distance == pytest.approx(result.velocity * period, rel=1e-14)


@pytest.mark.parametrize('omega_t_2pi, duty, stuck', [
    (0.66, 0.3, True),   # stuck about 59% of each period
    (0.5, 0.8, True),    # stuck about 73%
    (1.1, 0.3, False),   # slides all the time
    (0.9, 0.45, False),  # slides all the time
])
def test_agrees_with_solve_ivp_reference(omega_t_2pi, duty, stuck):
    period = period_of(omega_t_2pi)
    result = steady_state(PARAMS, period, duty)
    assert result.converged
    assert (result.stuck_time / period > 0.3) == stuck
    reference = reference_steady_state(PARAMS, period, duty)
    assert reference.converged
    assert abs(result.velocity - reference.velocity) < 1e-9 * PARAMS.velocity_scale
    assert abs(result.velocity) > 1e-3 * PARAMS.velocity_scale
    orbit = np.array([result.orbit.x_dot, result.orbit.xi, result.orbit.xi_dot])
    np.testing.assert_allclose(orbit, reference.orbit, rtol=0, atol=1e-8)


def test_steady_orbit_is_periodic_and_consistent():
    period = period_of(0.8)
    result = steady_state(PARAMS, period, 0.25)
    assert result.method == 'newton' and result.residual <= 1e-10
    assert 0.0 < result.multiplier < 1.0
    after, _ = propagate_piecewise(PARAMS, result.orbit, [PARAMS.F0, 0.0], [0.25 * period, 0.75 * period])
    assert after.x == pytest.approx(result.distance, rel=1e-12)
    assert after.x_dot == pytest.approx(result.orbit.x_dot, abs=1e-10 * PARAMS.velocity_scale)
    assert after.xi == pytest.approx(result.orbit.xi, abs=1e-10 * PARAMS.F0 / PARAMS.c)
    assert result.velocity_dimensionless == pytest.approx(result.velocity / PARAMS.velocity_scale, rel=1e-14)


@pytest.mark.parametrize('paper_2pi, bracket_2pi, jump', [(1.0, (0.95, 1.07), True), (1.14, (1.07, 1.25), False)])
def test_fig3_sign_changes_match_the_paper(paper_2pi, bracket_2pi, jump):
    low, high = (value * TWO_PI for value in bracket_2pi)
    ends = [steady_state(PARAMS, value / PARAMS.omega, 0.3) for value in (low, high)]
    assert all(end.converged for end in ends)
    assert np.sign(ends[0].velocity) != np.sign(ends[1].velocity)
    change = paper.locate_sign_change(PARAMS, low, high, 0.3)  # brentq on V(omega T)
    assert abs(change.omega_T_2pi - paper_2pi) <= 0.01
    # At 2 pi V jumps through the resonance; at 1.14 * 2 pi it passes through zero.
    assert change.jump == jump
    assert np.sign(change.velocity_left_dimensionless) == np.sign(ends[0].velocity)
    assert np.sign(change.velocity_right_dimensionless) == np.sign(ends[1].velocity)


def test_fig2_shapes_pre_and_post_resonance():
    duties = np.arange(0.05, 0.5, 0.05)
    post = steady_state_grid(PARAMS, np.full(duties.size, period_of(0.66)), duties).velocity_dimensionless
    pre = steady_state_grid(PARAMS, np.full(duties.size, period_of(1.10)), duties).velocity_dimensionless
    assert post.min() < 0.0 and post.max() <= 0.0 + 1e-12  # minimum, negative, in (0, 1/2)
    assert pre.max() > 0.0 and pre.min() >= -1e-12         # maximum, positive, in (0, 1/2)


def test_unconverged_results_are_never_presented_as_converged():
    result = steady_state(PARAMS, period_of(1.0), 0.3, max_periods=40)  # resonance: no bounded orbit
    assert not result.converged
    assert result.method == 'none'
    assert result.residual > 1e-10
    limited = steady_state(PARAMS, period_of(0.66), 0.3, max_periods=2)
    assert not limited.converged and limited.method == 'none' and limited.periods <= 2


def test_piecewise_steady_state_equals_pwm():
    period = period_of(0.7)
    pwm = steady_state(PARAMS, period, 0.35)
    pieces = steady_state_piecewise(PARAMS, [PARAMS.F0, 0.0], [0.35 * period, 0.65 * period])
    assert pieces.converged
    assert pieces.velocity == pytest.approx(pwm.velocity, rel=1e-9)
    # A 1 ms schedule with the same on-time, as the supply executes it.
    steps = [PARAMS.F0] * 21 + [0.0] * 39
    schedule = steady_state_piecewise(PARAMS, steps, [1e-3] * 60)
    reference = steady_state(PARAMS, 0.060, 21 / 60)
    assert schedule.velocity == pytest.approx(reference.velocity, rel=1e-9)


def test_amplitude_force_scales_the_dimensionless_velocity():
    weak = steady_state(PARAMS, 0.06, 0.3, force=1.0)
    assert weak.converged
    assert weak.velocity_dimensionless == pytest.approx(weak.velocity * PARAMS.c / (1.0 * PARAMS.omega), rel=1e-14)
    assert weak.velocity != pytest.approx(steady_state(PARAMS, 0.06, 0.3).velocity, rel=1e-3)
    idle = steady_state(PARAMS, 0.06, 0.3, force=0.0)
    assert idle.converged and idle.velocity == 0.0 and idle.velocity_dimensionless == 0.0


@pytest.mark.parametrize('kwargs, message', [
    ({'period': 0.0, 'duty': 0.3}, r'period must lie in \(0, 90\.78\d*\] s \(1000 natural periods'),
    ({'period': math.nan, 'duty': 0.3}, r'period must lie in \(0, '),
    ({'period': 1e6, 'duty': 0.3}, r'period must lie in \(0, 90\.78\d*\] s .* got 1000000\.0'),
    ({'period': 0.05, 'duty': 0.3, 'amplitude': math.inf}, 'amplitude must be a finite voltage'),
    ({'period': 0.05, 'duty': 0.0}, r'duty must lie in the open interval \(0, 1\)'),
    ({'period': 0.05, 'duty': 1.0}, r'duty must lie in the open interval \(0, 1\)'),
    ({'period': 0.05, 'duty': math.nan}, r'duty must lie in the open interval \(0, 1\)'),
    ({'period': 0.05, 'duty': 0.3, 'force': -1.0}, 'force must be finite and >= 0 N'),
    ({'period': 0.05, 'duty': 0.3, 'tol': 0.0}, 'tol must be finite and > 0'),
    ({'period': 0.05, 'duty': 0.3, 'max_periods': 0}, 'max_periods must be an integer >= 1'),
])
def test_steady_state_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        steady_state(PARAMS, **kwargs)


def test_steady_state_needs_friction():
    frictionless = PARAMS.replace(mu=0.0)
    with pytest.raises(ValueError, match='mu must be > 0'):
        steady_state(frictionless, 0.05, 0.3)
    with pytest.raises(ValueError, match='mu must be > 0'):
        steady_state_grid(frictionless, [0.05], [0.3])


def test_grid_matches_single_points_and_keeps_input_order():
    periods, duties = pwm_grid(0.020, 0.200, 0.001)
    assert periods.size == sum(n - 1 for n in range(20, 201))
    rng = np.random.default_rng(3)
    pick = rng.choice(periods.size, 60, replace=False)  # shuffled order
    seen = []
    grid = steady_state_grid(PARAMS, periods[pick], duties[pick], jobs=2, progress=seen.append)
    assert seen and seen[-1] == 60 and seen == sorted(seen)
    assert grid.converged.all()
    for i in range(0, 60, 6):
        single = steady_state(PARAMS, periods[pick][i], duties[pick][i])
        assert grid.velocity[i] == pytest.approx(single.velocity, rel=1e-8, abs=1e-13)
        assert grid.friction_work[i] == pytest.approx(single.friction_work, rel=1e-8, abs=1e-15)
        assert grid.method[i] == 'newton'
    np.testing.assert_array_equal(grid.period, periods[pick])
    with pytest.raises(ValueError, match='duties must lie in the open interval'):
        steady_state_grid(PARAMS, [0.05], [1.0])
    with pytest.raises(ValueError, match='same length'):
        steady_state_grid(PARAMS, [0.05, 0.06], [0.5])

