"""End stops of the core (issue 18): the impact law, resting contact, invariants, and three independent checks.

The impact law (capsubot_sim.model._kernel): Newton's restitution on the
core's relative velocity, the momentum of core and housing conserved (no
impulsive friction), resting contact once the rebound is slower than 1e-6 of
omega * stroke. Checked against invariants (energy with e = 1 and no
friction, momentum without friction, no penetration), against the rigid
limit of a stiff spring-dashpot contact with Coulomb friction at a tiny
step, against the fixed-step integrator with event bisection of
fixed_step.py, and against scipy's solve_ivp (capsubot_sim.model.reference).
"""
import math

import numpy as np
import pytest

import fixed_step
from capsubot_sim.model import (
    CapsuleState,
    ModelParams,
    _kernel,
    evaluate,
    propagate,
    propagate_piecewise,
    propagate_voltages,
    steady_state,
    steady_state_grid,
)
from capsubot_sim.model.reference import reference_steady_state
from capsubot_sim.simulator import ScheduleRequest, Simulator

STOPS = ModelParams(stop_backward=0.002, stop_forward=0.003, restitution=0.6)
# The integrator with stops: coil lag and a force that grows as the core is pulled in.
STOPS_LAG = STOPS.replace(coil_time_constant=0.002, force_gradient=20.0)


def _energy(params, state):
    """Kinetic energy of housing and core plus the spring's (J)."""
    return (0.5 * params.M * state.x_dot ** 2 + 0.5 * params.m * (state.x_dot + state.xi_dot) ** 2
            + 0.5 * params.c * state.xi ** 2)


def _momentum(params, state):
    return (params.M + params.m) * state.x_dot + params.m * state.xi_dot


def _accumulated(params, voltages, durations):
    """The kernel's accumulators over pieces of voltage from rest (both engines)."""
    state = CapsuleState()
    acc = _kernel.new_accumulators()
    drives = np.asarray(voltages, dtype=float) / params.nominal_voltage
    args = (params.kernel_constants, state.x, state.x_dot, state.xi, state.xi_dot)
    if params.closed_form:
        _kernel.run_pieces(*args, drives * params.F0, np.asarray(durations, dtype=float), np.empty(0),
                           np.empty((_kernel.N_OUT, 0)), acc)
    else:
        _kernel.integrate_pieces(*args, state.current, drives, np.asarray(durations, dtype=float), np.empty(0),
                                 np.empty((_kernel.N_OUT, 0)), acc)
    return acc


# --- invariants ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('params', [STOPS.replace(mu=0.0, restitution=1.0),
                                    STOPS_LAG.replace(mu=0.0, restitution=1.0)], ids=['exact', 'integrator'])
def test_elastic_impacts_without_friction_conserve_energy_and_momentum(params):
    voltages, durations = [12.0, 0.0] * 10, [0.02, 0.03] * 10
    final, _ = propagate_voltages(params, CapsuleState(), voltages, durations)
    acc = _accumulated(params, voltages, durations)
    assert acc[_kernel.ACC_IMPACTS] >= 10
    assert acc[_kernel.ACC_IMPACT_LOSS] == pytest.approx(0.0, abs=1e-18)
    # The solenoid's work is all there is: kinetic + spring energy at the end (to the engine's
    # accuracy on the scale of the work of one stroke).
    stroke_work = params.F0 * (params.stop_backward + params.stop_forward)
    tolerance = 1e-13 if params.closed_form else 1e-8
    assert abs(_energy(params, final) - acc[_kernel.ACC_SOLENOID_WORK]) <= tolerance * stroke_work
    # Internal forces and impacts only: the total momentum stays zero.
    assert abs(_momentum(params, final)) <= tolerance * params.m * 1.0


@pytest.mark.parametrize('params', [STOPS, STOPS_LAG], ids=['exact', 'integrator'])
def test_energy_balance_with_friction_and_inelastic_impacts(params):
    """solenoid work = kinetic + spring energy + friction work + kinetic energy lost in impacts."""
    voltages, durations = [12.0, 0.0] * 12, [0.03, 0.05] * 12
    final, _ = propagate_voltages(params, CapsuleState(), voltages, durations)
    acc = _accumulated(params, voltages, durations)
    assert acc[_kernel.ACC_IMPACT_LOSS] > 0.1 * acc[_kernel.ACC_SOLENOID_WORK]
    balance = (_energy(params, final) + acc[_kernel.ACC_FRICTION_WORK] + acc[_kernel.ACC_IMPACT_LOSS]
               - acc[_kernel.ACC_SOLENOID_WORK])
    assert abs(balance) <= (1e-13 if params.closed_form else 1e-8) * acc[_kernel.ACC_SOLENOID_WORK]


@pytest.mark.parametrize('params', [STOPS, STOPS_LAG], ids=['exact', 'integrator'])
def test_the_core_never_passes_a_stop(params):
    voltages, durations = [12.0, 0.0] * 20, [0.015, 0.035] * 20
    _, samples = propagate_voltages(params, CapsuleState(), voltages, durations, np.linspace(0.0, 1.0, 20001))
    assert samples.xi.max() <= params.stop_forward and samples.xi.min() >= -params.stop_backward
    acc = _accumulated(params, voltages, durations)
    # Reached, and not passed by even a round-off.
    assert acc[_kernel.ACC_XI_MAX] == params.stop_forward and acc[_kernel.ACC_XI_MIN] >= -params.stop_backward


def test_an_impact_kicks_a_sticking_housing_into_sliding():
    """No impulsive friction: the momentum exchange goes to the housing even though it sticks."""
    params = ModelParams(stop_forward=0.003, restitution=0.5)
    before = CapsuleState(xi=params.stop_forward - 1e-9, xi_dot=0.5)  # just short of the stop, stuck
    after, _ = propagate(params, before, 0.0, 1e-8)
    share = params.m / (params.M + params.m)
    assert after.xi_dot == pytest.approx(-0.5 * 0.5, rel=1e-6)
    assert after.x_dot == pytest.approx(share * 1.5 * 0.5, rel=1e-6) and after.slip == 1


# --- resting contact ----------------------------------------------------------------------------------

@pytest.mark.parametrize('params', [STOPS, STOPS_LAG], ids=['exact', 'integrator'])
def test_a_core_pressed_into_its_stop_comes_to_rest_on_it(params):
    """A constant pull beyond the stop: the bounces die out (finitely many), then the core rests on the
    stop with the housing and stays; switched off, it is released."""
    final, samples = propagate_voltages(params, CapsuleState(), [12.0], [0.2], np.linspace(0.1, 0.2, 101))
    assert (final.xi, final.xi_dot, final.x_dot) == (params.stop_forward, 0.0, 0.0)
    assert np.all(samples.xi == params.stop_forward) and np.all(samples.friction == 0.0)  # the pair needs none
    acc = _accumulated(params, [12.0], [0.2])
    # e = 0.6 from ~0.1 m/s down to the contact speed: about log(1e5)/log(1/0.6) ~ 23 impacts, not infinitely many.
    assert 5 <= acc[_kernel.ACC_IMPACTS] <= 40
    assert acc[_kernel.ACC_CONTACT_TIME] > 0.1
    released, _ = propagate_voltages(params, final, [0.0], [0.005])
    assert released.xi < params.stop_forward


def test_resting_contact_carries_over_between_calls():
    """The state holds no contact flag: a core resting on the stop is exactly there, so a propagation
    cut into pieces is the same motion."""
    whole, _ = propagate_voltages(STOPS, CapsuleState(), [12.0, 0.0, 12.0], [0.1, 0.04, 0.06])
    state = CapsuleState()
    for voltage, duration in ((12.0, 0.05), (12.0, 0.05), (0.0, 0.04), (12.0, 0.06)):
        state, _ = propagate_voltages(STOPS, state, [voltage], [duration])
    assert state.x == pytest.approx(whole.x, rel=1e-12) and state.xi == pytest.approx(whole.xi, rel=1e-12)


# --- independent checks -------------------------------------------------------------------------------

def _penalty_impact(params, w0, stiffness, step):
    """One impact of a core at w0 (m/s) on a spring-dashpot stop (stiffness N/m, damping ratio 0.2)
    with a sticking housing, Coulomb friction, no spring or solenoid force: returns (x_dot, xi_dot)
    after the contact. Semi-implicit Euler at `step` (s)."""
    reduced = params.M * params.m / (params.M + params.m)
    damping = 2.0 * 0.2 * math.sqrt(stiffness * reduced)
    friction = params.N
    v, xi, w = 0.0, params.stop_forward, w0
    for _ in range(int(10.0 * math.pi * math.sqrt(reduced / stiffness) / step)):
        depth = xi - params.stop_forward
        contact = max(0.0, stiffness * depth + damping * w) if depth > 0.0 else 0.0  # pushes the core back
        push = contact  # on the housing, forward
        if v == 0.0 and abs(push) <= friction:
            housing = 0.0
        else:
            direction = math.copysign(1.0, v) if v != 0.0 else math.copysign(1.0, push)
            housing = (push - friction * direction) / params.M
        core = -contact / params.m - housing
        v_new = v + step * housing
        if v != 0.0 and v * v_new < 0.0:
            v_new = 0.0
        v = v_new
        w += step * core
        xi += step * w
        if depth < 0.0 and w < 0.0 and contact == 0.0 and xi < params.stop_forward - 1e-6:
            break
    return v, w


def test_the_impact_law_is_the_rigid_limit_of_a_stiff_contact_with_coulomb_friction():
    """A compliant stop with Coulomb friction on a sticking housing tends, as it stiffens, to the rigid
    law with the compliant stop's own restitution: the friction impulse N * (contact time) vanishes."""
    w0 = 0.3
    errors = []
    for stiffness in (1e6, 1e7, 1e8):
        step = 1e-9 * math.sqrt(1e8 / stiffness)
        _, w_free = _penalty_impact(ModelParams(stop_forward=0.003, mu=0.0), w0, stiffness, step)
        params = ModelParams(stop_forward=0.003, mu=0.3, restitution=-w_free / w0)
        v_rigid, w_rigid, _ = _kernel.impact(params.kernel_constants, 0.0, w0)
        v, w = _penalty_impact(params, w0, stiffness, step)
        errors.append(abs(v - v_rigid) / v_rigid)
        assert w == pytest.approx(w_rigid, rel=0.01)
    assert 0.4 < params.restitution < 0.8
    # The friction impulse falls with the contact time, as 1 / sqrt(stiffness).
    for stiffer, softer in zip(errors[1:], errors[:-1], strict=True):
        assert softer / stiffer == pytest.approx(math.sqrt(10.0), rel=0.3)
    assert errors[-1] < 3e-3


# Velocity tolerances on the scale F0 omega / c: the exact engine to round-off, the integrator to its
# accuracy at 60 steps per natural period (a relative 1e-6 of V would be tighter where V is small).
EXACT_DV = 1e-11
INTEGRATOR_DV = 1e-8


@pytest.mark.parametrize('params', [STOPS, STOPS_LAG], ids=['exact', 'integrator'])
@pytest.mark.parametrize('period, duty, impacts', [(0.08, 0.3, 1), (0.12, 0.6, 7), (0.15, 0.5, 19)],
                         ids=['one impact', 'seven impacts', 'resting contact'])
def test_the_steady_orbit_with_stops_is_periodic_for_an_independent_fixed_step_integrator(params, period, duty,
                                                                                         impacts):
    result = steady_state(params, period, duty)
    assert result.converged and result.impacts >= impacts and (result.contact_time > 0.0) == (impacts > 10)
    orbit = result.orbit
    y, distance = fixed_step.pwm_periods(params, period, duty, 1,
                                         [0.0, orbit.x_dot, orbit.xi, orbit.xi_dot, orbit.current], step=1e-5)
    tolerance = EXACT_DV if params.closed_form else INTEGRATOR_DV
    assert abs(distance[0] / period - result.velocity) <= tolerance * params.velocity_scale
    scale = np.array([params.velocity_scale, params.F0 / params.c, params.velocity_scale])
    assert np.max(np.abs(y[1:4] - [orbit.x_dot, orbit.xi, orbit.xi_dot]) / scale) <= 100 * tolerance


@pytest.mark.parametrize('params, period, duty', [(STOPS, 0.08, 0.3), (STOPS_LAG, 0.15, 0.5)],
                         ids=['exact', 'integrator, resting contact'])
def test_the_steady_state_with_stops_agrees_with_solve_ivp(params, period, duty):
    result = steady_state(params, period, duty)
    reference = reference_steady_state(params, period, duty)
    assert result.converged and reference.converged
    assert abs(result.velocity - reference.velocity) <= INTEGRATOR_DV * params.velocity_scale


# --- off by default, and in the simulator -------------------------------------------------------------

def test_without_stops_the_restitution_changes_nothing():
    periods, duties = np.array([0.05, 0.09, 0.12]), np.array([0.3, 0.5, 0.8])
    plain = steady_state_grid(ModelParams(), periods, duties)
    other = steady_state_grid(ModelParams(restitution=0.9), periods, duties)
    assert np.array_equal(plain.velocity, other.velocity) and np.array_equal(plain.orbit, other.orbit)
    assert not plain.stop_hit.any() and np.all(plain.impacts == 0.0)
    lagging = ModelParams(coil_time_constant=0.002, force_gradient=20.0)
    assert steady_state(lagging, 0.06, 0.3).velocity == steady_state(lagging.replace(restitution=0.1), 0.06,
                                                                       0.3).velocity


def test_a_state_beyond_a_stop_is_refused():
    with pytest.raises(ValueError, match='beyond the forward stop'):
        propagate_piecewise(STOPS, CapsuleState(xi=0.004), [1.0], [0.01])
    with pytest.raises(ValueError, match='beyond the backward stop'):
        propagate_voltages(STOPS_LAG, CapsuleState(xi=-0.0021), [12.0], [0.01])


def test_the_simulator_runs_a_model_with_stops_at_its_steady_state_velocity():
    sim = Simulator(STOPS_LAG)
    sim.submit(ScheduleRequest(0, 0.001, [12.0] * 70 + [0.0] * 30, sequence=1))
    period_ns = 100_000_000
    sim.advance(100 * period_ns)
    x0 = sim.state.x
    result = sim.advance(140 * period_ns)
    velocity = (sim.state.x - x0) / (40 * period_ns * 1e-9)
    expected = evaluate(STOPS_LAG, 0.1, 0.7)
    assert expected.status == 'converged' and expected.stop_hit
    assert velocity == pytest.approx(expected.velocity, rel=1e-7)
    assert result.states.xi.max() <= STOPS_LAG.stop_forward and result.states.xi.min() >= -STOPS_LAG.stop_backward


def test_a_rebound_lower_than_the_round_off_of_the_swing_still_returns_to_the_stop():
    """A core 0.14 nm short of the stop, pressed into it: its rebounds of a few femtometres lie within
    round-off of its 5 mm swing about an equilibrium beyond the stop, yet each comes back to the stop
    (found by a random search: the level at the swing's far turning point was taken for a graze)."""
    params = ModelParams(stop_backward=0.0031475193503081303, stop_forward=0.0012716078164942567,
                         restitution=0.19959993129856413, mu=0.5417543271957735)
    start = CapsuleState(x_dot=0.005019297604862119, xi=0.0012716076765942645, xi_dot=0.00022194337644865556,
                         slip=1)
    final, samples = propagate(params, start, 1.25, 1e-4, np.linspace(0.0, 1e-4, 1001))
    assert samples.xi.max() <= params.stop_forward
    assert (final.xi, final.xi_dot) == (params.stop_forward, 0.0)  # resting on it
