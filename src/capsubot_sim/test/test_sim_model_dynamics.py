"""Exact event-driven propagation: event logic, invariants, agreement with solve_ivp."""
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from capsubot_sim.model import CapsuleState, ModelParams, propagate, propagate_piecewise
from capsubot_sim.model.reference import reference_piece

PARAMS = ModelParams()
C, N, M, m = PARAMS.c, PARAMS.N, PARAMS.M, PARAMS.m
OMEGA_STICK = math.sqrt(C / m)


def as_vector(state):
    return np.array([state.x, state.x_dot, state.xi, state.xi_dot])


def scaled_error(a, b):
    """Max difference of two state vectors in units of F0/c (positions) and F0 omega/c (rates)."""
    length = PARAMS.F0 / C
    speed = PARAMS.velocity_scale
    return float(np.max(np.abs(a - b) / np.array([length, speed, length, speed])))


def test_stick_holds_while_spring_force_within_static_friction():
    force = 0.5  # the core swings about F/c with amplitude F/c: |c xi - Fe| <= 0.5 N < N
    times = np.linspace(0.0, 1.0, 2001)
    final, samples = propagate(PARAMS, CapsuleState(), force, 1.0, times)
    assert final.stuck and final.x == 0.0 and final.x_dot == 0.0
    assert samples.stuck.all()
    assert np.all(samples.x == 0.0) and np.all(samples.x_dot == 0.0)
    np.testing.assert_allclose(samples.xi, force / C * (1.0 - np.cos(OMEGA_STICK * times)), atol=1e-15)
    np.testing.assert_allclose(samples.friction, -(C * samples.xi - force), atol=1e-12)
    assert np.max(np.abs(samples.friction)) <= N


def test_stick_holds_when_swing_only_touches_the_threshold():
    force = 0.3
    start = CapsuleState(xi=(force + N) / C)  # |c xi - Fe| = N at a turning point, xi_dot = 0
    final, samples = propagate(PARAMS, start, force, 0.5, np.linspace(0.0, 0.5, 501))
    assert samples.stuck.all() and final.stuck
    assert final.x == 0.0


def test_stick_breaks_exactly_when_threshold_is_exceeded():
    force = 0.2
    swing = 2.0 * N / C  # core amplitude twice the stick half-width N/c
    start = CapsuleState(xi=force / C, xi_dot=swing * OMEGA_STICK)
    exit_time = math.asin(0.5) / OMEGA_STICK  # c u = c swing sin(w t) reaches N
    before, _ = propagate(PARAMS, start, force, exit_time * (1.0 - 1e-9))
    assert before.stuck and before.x_dot == 0.0
    after, _ = propagate(PARAMS, start, force, exit_time * (1.0 + 1e-6))
    assert after.slip == 1 and after.x_dot > 0.0
    # The slip starts at zero acceleration, so x_dot grows like t^2 at first.
    assert after.x_dot < 1e-9
    later, samples = propagate(PARAMS, start, force, 0.05, np.linspace(0.0, 0.05, 101))
    assert samples.stuck[samples.t < exit_time].all()
    assert not samples.stuck[samples.t > exit_time][0]
    reference, _ = reference_piece(PARAMS, as_vector(start), force, 0.05)
    assert scaled_error(as_vector(later), reference) < 1e-6


def test_slip_starting_exactly_at_threshold_is_not_its_own_stop_event():
    force = 0.6
    start = CapsuleState(xi=(force - N) / C, xi_dot=-0.2)  # c xi - Fe = -N, magnitude growing
    final, samples = propagate(PARAMS, start, force, 1e-3, np.linspace(1e-6, 1e-3, 50))
    assert not samples.stuck.any()
    assert np.all(samples.x_dot < 0.0)
    reference, _ = reference_piece(PARAMS, as_vector(start), force, 1e-3)
    assert scaled_error(as_vector(final), reference) < 1e-7


def test_at_threshold_with_shrinking_spring_force_the_housing_sticks():
    force = 0.6
    start = CapsuleState(xi=(force - N) / C, xi_dot=+0.2)  # c xi - Fe = -N, magnitude shrinking
    _, samples = propagate(PARAMS, start, force, 1e-3, np.linspace(0.0, 1e-3, 20))
    assert samples.stuck.all()


def test_slide_ends_in_stick_when_static_friction_can_hold():
    start = CapsuleState(x_dot=0.01, xi=0.0, slip=1)  # spring relaxed, no force: only friction decelerates
    times = np.linspace(0.0, 0.02, 2001)
    final, samples = propagate(PARAMS, start, 0.0, 0.02, times)
    assert final.stuck and final.x_dot == 0.0
    stuck_from = samples.t[np.argmax(samples.stuck)]
    assert 0.0 < stuck_from < 0.02
    moving = ~samples.stuck
    assert np.all(samples.x_dot[moving] >= 0.0)
    assert np.all(samples.friction[moving] == -N)
    assert np.all(samples.x[samples.stuck] == final.x)
    assert np.all(np.abs(C * samples.xi[samples.stuck]) <= N)
    reference, _ = reference_piece(PARAMS, as_vector(start), 0.0, 0.02)
    assert scaled_error(as_vector(final), reference) < 1e-7


def test_slide_reverses_without_sticking_when_spring_force_exceeds_friction():
    start = CapsuleState(x_dot=0.01, xi=-3.0 * N / C, slip=1)  # spring pulls the housing back with 3 N
    times = np.linspace(0.0, 0.004, 401)
    final, samples = propagate(PARAMS, start, 0.0, 0.004, times)
    assert not samples.stuck.any()
    signs = np.sign(samples.x_dot[1:])
    assert signs[0] > 0.0 and signs[-1] < 0.0
    assert np.count_nonzero(np.diff(signs)) == 1  # a single reversal
    assert np.all(samples.friction[samples.x_dot < 0.0] == N)
    reference, _ = reference_piece(PARAMS, as_vector(start), 0.0, 0.004)
    assert scaled_error(as_vector(final), reference) < 1e-7


def test_force_switching_while_stuck():
    # 0 -> 0.5 N keeps the housing stuck (|c xi - Fe| <= 0.5 N); 0.5 -> 1.25 N at xi = 0 exceeds N.
    swing_period = 2.0 * math.pi / OMEGA_STICK
    durations = [0.01, swing_period, 0.002]
    forces = [0.0, 0.5, 1.25]
    switch = durations[0] + durations[1]
    times = np.concatenate([np.linspace(0.0, switch, 300, endpoint=False), switch + np.linspace(1e-6, 0.002, 20)])
    final, samples = propagate_piecewise(PARAMS, CapsuleState(), forces, durations, times)
    assert samples.stuck[samples.t < switch].all()
    assert not samples.stuck[samples.t > switch].any()
    assert np.all(samples.x_dot[samples.t > switch] < 0.0)  # the core pulled forward pushes the housing back
    np.testing.assert_array_equal(samples.force, np.where(times < durations[0], 0.0,
                                                          np.where(times < switch, 0.5, 1.25)))
    reference = np.zeros(4)
    for force, duration in zip(forces, durations, strict=False):
        reference, _ = reference_piece(PARAMS, reference, force, duration)
    assert scaled_error(as_vector(final), reference) < 1e-7


def test_zero_duration_and_empty_schedule_leave_the_state_alone():
    state = CapsuleState(x=0.1, x_dot=0.2, xi=0.001, xi_dot=-0.3, slip=1)
    assert propagate(PARAMS, state, 1.25, 0.0)[0] == state
    final, samples = propagate_piecewise(PARAMS, state, [], [], [0.0])
    assert final == state
    assert samples.x[0] == state.x and samples.x_dot[0] == state.x_dot


def test_samples_equal_separate_propagation_and_splitting_is_exact():
    forces = [1.25, 0.0] * 5
    durations = [0.015, 0.035] * 5
    times = np.sort(np.random.default_rng(1).uniform(0.0, 0.25, 40))
    final, samples = propagate_piecewise(PARAMS, CapsuleState(), forces, durations, times)
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    for i in (0, 7, 19, 33, 39):
        t = times[i]
        piece = int(np.searchsorted(edges, t, side='right')) - 1
        head = list(durations[:piece]) + [t - edges[piece]]
        state, _ = propagate_piecewise(PARAMS, CapsuleState(), forces[:piece + 1], head)
        assert scaled_error(as_vector(state), np.array([samples.x[i], samples.x_dot[i], samples.xi[i],
                                                         samples.xi_dot[i]])) < 1e-11
    state = CapsuleState()
    for force, duration in zip(forces, durations, strict=False):
        for _ in range(10):
            state, _ = propagate(PARAMS, state, force, duration / 10)
    assert scaled_error(as_vector(state), as_vector(final)) < 1e-10


def test_without_friction_momentum_and_energy_are_conserved():
    params = PARAMS.replace(mu=0.0)
    force = 1.25
    start = CapsuleState(x_dot=0.1, xi=0.002, xi_dot=-0.05, slip=1)
    _, samples = propagate(params, start, force, 0.5, np.linspace(0.0, 0.5, 1001))
    momentum = params.M * samples.x_dot + params.m * (samples.x_dot + samples.xi_dot)
    energy = (0.5 * params.M * samples.x_dot ** 2 + 0.5 * params.m * (samples.x_dot + samples.xi_dot) ** 2
              + 0.5 * params.c * samples.xi ** 2 - force * samples.xi)
    np.testing.assert_allclose(momentum, momentum[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(energy, energy[0], rtol=0, atol=1e-15)


def test_energy_balance_with_friction_over_a_pwm_run():
    forces = [1.25, 0.0] * 4
    durations = [0.02, 0.04] * 4
    times = np.linspace(0.0, 0.24, 240001)
    final, samples = propagate_piecewise(PARAMS, CapsuleState(), forces, durations, times)

    def energy(v, xi, w):
        return 0.5 * M * v ** 2 + 0.5 * m * (v + w) ** 2 + 0.5 * C * xi ** 2

    speed = np.abs(samples.x_dot)
    friction_work = N * float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(times)))
    solenoid_work = float(np.sum(samples.force[:-1] * np.diff(samples.xi)))
    gained = energy(final.x_dot, final.xi, final.xi_dot)
    assert friction_work > 0.0
    assert gained == pytest.approx(solenoid_work - friction_work, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize('kwargs, message', [
    ({'forces': [1.0, 2.0], 'durations': [0.1]}, 'same length'),
    ({'forces': [math.nan], 'durations': [0.1]}, 'forces must be finite'),
    ({'forces': [1.0], 'durations': [-0.1]}, 'durations must be finite and >= 0 s'),
    ({'forces': [1.0], 'durations': [0.1], 'sample_times': [0.05, 0.01]}, 'sorted'),
    ({'forces': [1.0], 'durations': [0.1], 'sample_times': [0.2]}, r'lie in \[0, 0.1\] s'),
    ({'forces': [1.0], 'durations': [0.1], 'sample_times': [-1e-3]}, r'lie in \[0, 0.1\] s'),
    ({'forces': [1.0], 'durations': [0.1], 'sample_times': [math.nan]}, 'finite'),
])
def test_propagate_piecewise_rejects_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        propagate_piecewise(PARAMS, CapsuleState(), **kwargs)


def test_propagate_rejects_bad_force_and_duration():
    with pytest.raises(ValueError, match='force must be finite'):
        propagate(PARAMS, CapsuleState(), math.inf, 0.1)
    with pytest.raises(ValueError, match='duration must be finite and >= 0 s'):
        propagate(PARAMS, CapsuleState(), 1.0, -0.1)


@settings(max_examples=25, deadline=None)
@given(x_dot=st.floats(-0.3, 0.3), xi=st.floats(-0.01, 0.01), xi_dot=st.floats(-0.5, 0.5),
       force=st.floats(0.0, 2.0), duration=st.floats(0.0, 0.1))
# A stop followed by a backward slide of 0.16 ms: the reference used to end its segments at
# their start from then on (100 000 times, about 5 min) instead of integrating the slide.
@example(x_dot=0.1895345722225235, xi=-0.005156038991979534, xi_dot=-1.926639266226165e-256,
         force=0.6310513470577918, duration=0.08478170164788157)
def test_agrees_with_solve_ivp_reference(x_dot, xi, xi_dot, force, duration):
    start = CapsuleState(x_dot=x_dot, xi=xi, xi_dot=xi_dot, slip=int(np.sign(x_dot)))
    final, _ = propagate(PARAMS, start, force, duration)
    reference, _ = reference_piece(PARAMS, as_vector(start), force, duration, rtol=1e-11, atol=1e-14)
    assert scaled_error(as_vector(final), reference) < 1e-6
