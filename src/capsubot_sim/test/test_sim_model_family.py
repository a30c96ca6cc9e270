"""The model family (issue 12): the ideal model as its special case, the integrator's accuracy, symmetries.

The ideal model must reproduce what the code computed before the family
existed (data/ideal_reference.json, written by data/make_ideal_reference.py
from that commit's code) to the solver's tolerance (reference_comparisons.py,
data/README.md). The integrator of the electromechanical model is checked
against the closed form where both apply, against a 4x finer step of itself,
and against scipy's solve_ivp (DOP853, events) over whole PWM periods.
Proposition (9), V(tau) = -V(1 - tau), is tested where it holds and where it
does not.
"""
import math

import numpy as np
import pytest

from capsubot_sim.model import (
    CapsuleState,
    ModelParams,
    _kernel,
    propagate,
    propagate_piecewise,
    propagate_voltages,
    steady_state,
    steady_state_grid,
    steady_state_piecewise,
)
from capsubot_sim.model.reference import reference_voltage_piece
from capsubot_sim.simulator import ScheduleRequest, Simulator
from reference_comparisons import (
    REFERENCE,
    VELOCITY_SENSITIVITY,
    WORK_SENSITIVITY,
    grid_comparisons,
    sensitivities,
    simulator_comparisons,
    single_comparisons,
)

IDEAL = ModelParams()
# A solenoid like the prototype's might be: 2.5 ms coil lag, force ~ i^1.3, 25 %/cm stronger pulled in.
EXTENDED = ModelParams(coil_time_constant=0.0025, force_exponent=1.3, force_gradient=25.0)
SCALE = IDEAL.velocity_scale  # m/s per unit of dimensionless velocity


# --- defaults reproduce the ideal model of before ---------------------------------------------------
# Each comparison with the stored numbers, and why its bound is what the solver guarantees: see
# reference_comparisons.py and data/README.md.

def test_default_parameters_reproduce_the_velocities_of_before_on_the_map_grid():
    for key, amplitude in (('grid', 12.0), ('grid_10V', 10.0)):
        result, moving, comparisons = grid_comparisons(key, amplitude)
        assert result.converged.tolist() == REFERENCE[key]['converged']
        # Orbits on which the housing never moves: no slide at all, on every machine.
        assert np.all(result.velocity[~moving] == 0.0) and np.all(result.friction_work[~moving] == 0.0)
        assert moving.sum() >= 0.9 * moving.size and np.all(result.multiplier[moving] < 1.0)
        for comparison in comparisons:
            assert comparison.worst() <= 1.0, comparison.name


def test_default_parameters_reproduce_single_points_and_the_simulator_of_before():
    for point, result, comparisons in single_comparisons():
        assert result.converged == point['converged']
        for comparison in comparisons:
            assert comparison.worst() <= 1.0, comparison.name
    times, comparisons = simulator_comparisons()
    assert times.tolist() == REFERENCE['simulator']['time_ns']
    for comparison in comparisons:
        assert comparison.worst() <= 1.0, comparison.name


def test_the_reference_bounds_hold_the_sensitivity_of_velocity_and_work_to_the_orbit():
    checked = 0
    for key, amplitude in (('grid', 12.0), ('grid_10V', 10.0)):
        force = IDEAL.force_at_voltage(amplitude)
        result, moving, _ = grid_comparisons(key, amplitude)
        for i in np.flatnonzero(moving):
            point = (result.period[i], result.duty[i])
            velocity, work = sensitivities(IDEAL, *point, force, result.orbit[i])
            assert velocity <= VELOCITY_SENSITIVITY and work <= WORK_SENSITIVITY, point
            checked += 1
    for point, result, _ in single_comparisons():
        params = IDEAL.replace(mu=point['mu'])
        orbit = [result.orbit.x_dot, result.orbit.xi, result.orbit.xi_dot]
        force = point['force'] or params.F0
        velocity, _ = sensitivities(params, point['period'], point['duty'], force, orbit)
        assert velocity <= VELOCITY_SENSITIVITY, point
        checked += 1
    assert checked > 220


def test_an_exponent_alone_keeps_the_closed_form_with_the_force_of_the_voltage():
    params = ModelParams(force_exponent=2.0)
    assert params.closed_form
    by_voltage = steady_state(params, 0.07, 0.35, amplitude=6.0)
    by_force = steady_state(IDEAL, 0.07, 0.35, force=1.25 * 0.25)
    assert by_voltage.velocity == by_force.velocity


# --- the integrator ---------------------------------------------------------------------------------

def _integrator_steady_state(params, period, duty, steps=None):
    """The steady state with the integrator engine forced on (also for a closed-form model)."""
    constants = params.integrator_constants(steps).copy()
    constants[_kernel.K_ENGINE] = _kernel.ENGINE_INTEGRATOR
    scales = np.array([params.velocity_scale, params.F0 / params.c, params.velocity_scale])
    orbit, acc = np.empty(3), np.empty(_kernel.N_ACC)
    velocity, residual, method, _, _ = _kernel.steady_orbit(
        constants, np.array([1.0, 0.0]), np.array([duty * period, (1 - duty) * period]), period, scales,
        np.zeros(3), 3, 1e-10, 3000, orbit, acc)
    assert method == _kernel.METHOD_NEWTON and residual <= 1e-10
    return velocity


@pytest.mark.parametrize('period, duty', [(0.06, 0.3), (0.1, 0.7), (0.03, 0.4), (0.15, 0.2)])
def test_the_integrator_matches_the_closed_form_on_the_ideal_model(period, duty):
    exact = steady_state(IDEAL, period, duty)
    assert abs(_integrator_steady_state(IDEAL, period, duty) - exact.velocity) <= 1e-8 * SCALE


@pytest.mark.parametrize('params', [EXTENDED, ModelParams(coil_time_constant=0.001),
                                    ModelParams(force_gradient=-40.0, force_exponent=0.8)],
                         ids=['lag+exponent+gradient', 'lag', 'gradient+exponent'])
@pytest.mark.parametrize('period, duty', [(0.06, 0.3), (0.1, 0.7)])
def test_the_integrator_is_within_its_stated_accuracy_of_a_4x_finer_step(params, period, duty):
    default = steady_state(params, period, duty)
    coarse = steady_state(params, period, duty, steps_per_period=30)
    fine = steady_state(params, period, duty, steps_per_period=240)
    assert default.converged and fine.converged and default.method == 'newton'
    error = abs(default.velocity - fine.velocity)
    assert error <= 1e-6 * abs(fine.velocity)
    # Fifth order: halving the step cuts the error about 32x; at least 12x is asked here.
    assert abs(coarse.velocity - fine.velocity) >= 12.0 * error


def _reference_run(params, voltages, durations, state, rtol=1e-12):
    y = np.array([state.x, state.x_dot, state.xi, state.xi_dot, state.current])
    for voltage, duration in zip(voltages, durations, strict=False):
        y = reference_voltage_piece(params, y, voltage / params.nominal_voltage, duration, rtol=rtol, atol=1e-15)
    return y


def test_the_integrator_agrees_with_solve_ivp_with_events_over_whole_periods():
    """Five periods from rest with stick-slip in each (both events), against DOP853 at rtol 1e-12."""
    voltages = [12.0, 0.0] * 5
    durations = [0.021, 0.049] * 5
    final, _ = propagate_voltages(EXTENDED, CapsuleState(), voltages, durations)
    y = _reference_run(EXTENDED, voltages, durations, CapsuleState())
    travel = abs(y[0])
    assert travel > 1e-3  # it moved millimetres
    assert abs(final.x - y[0]) <= 1e-8 * travel
    assert final.xi == pytest.approx(y[2], abs=1e-9 * EXTENDED.F0 / EXTENDED.c)
    assert final.current == pytest.approx(y[4], rel=1e-12)
    _, samples = propagate_voltages(EXTENDED, CapsuleState(), voltages, durations,
                                    sample_times=np.linspace(0.0, 0.35, 701))
    assert samples.stuck.any() and (samples.x_dot > 0).any() and (samples.x_dot < 0).any()


@pytest.mark.parametrize('period, duty', [(0.06, 0.3), (0.12, 0.65)])
def test_the_steady_orbit_is_periodic_for_solve_ivp_too(period, duty):
    """One period of DOP853 (rtol 1e-12, events) from the integrator's orbit returns to it."""
    result = steady_state(EXTENDED, period, duty)
    on = duty * period
    y = _reference_run(EXTENDED, [12.0, 0.0], [on, period - on], result.orbit)
    assert y[0] / period == pytest.approx(result.velocity, rel=1e-7)
    scale = np.array([SCALE, EXTENDED.F0 / EXTENDED.c, SCALE])
    orbit = np.array([result.orbit.x_dot, result.orbit.xi, result.orbit.xi_dot])
    assert np.max(np.abs(y[1:4] - orbit) / scale) <= 1e-7
    assert y[4] == pytest.approx(result.orbit.current, rel=1e-10)


def test_the_coil_current_carries_over_and_lags_the_voltage():
    state, samples = propagate_voltages(EXTENDED, CapsuleState(), [12.0], [0.0025],
                                        sample_times=[0.0, 0.0025])
    assert samples.current[0] == 0.0
    assert state.current == pytest.approx(1.0 - math.exp(-1.0), rel=1e-14)  # one time constant
    assert samples.force[-1] == pytest.approx(
        1.25 * state.current ** 1.3 * (1.0 + 25.0 * state.xi), rel=1e-14)
    half, _ = propagate_voltages(EXTENDED, CapsuleState(), [12.0, 0.0], [0.02, 0.01])
    rest, _ = propagate_voltages(EXTENDED, half, [0.0], [0.02])
    whole, _ = propagate_voltages(EXTENDED, CapsuleState(), [12.0, 0.0, 0.0], [0.02, 0.01, 0.02])
    assert rest.current == pytest.approx(whole.current, rel=1e-12)
    assert rest.x == pytest.approx(whole.x, rel=1e-7)


def test_an_event_that_begins_and_ends_inside_one_step_is_found():
    """A backward slip of 1e-7 m/s that stops after 2 us, sticks 70 us and slips back, all inside the
    integrator's first 1.5 ms step (found by hypothesis against the closed form)."""
    start = CapsuleState(x_dot=-1.192092896e-07, xi_dot=-0.5, slip=-1)
    exact, _ = propagate(IDEAL, start, 0.75, 0.0625)
    constants = IDEAL.kernel_constants.copy()
    constants[_kernel.K_ENGINE] = _kernel.ENGINE_INTEGRATOR
    x, v, xi, w, _, mode, events = _kernel.integrate_pieces(
        constants, 0.0, start.x_dot, 0.0, start.xi_dot, 0.6, np.array([0.6]), np.array([0.0625]), np.empty(0),
        np.empty((_kernel.N_OUT, 0)), np.zeros(_kernel.N_ACC))
    assert events == 3 and mode == exact.slip == 1
    assert x == pytest.approx(exact.x, rel=1e-7) and v == pytest.approx(exact.x_dot, rel=1e-6)
    y = _reference_run(IDEAL, [0.75 / 1.25 * 12.0], [0.0625], start)
    assert y[0] == pytest.approx(exact.x, rel=1e-7)


def test_the_closed_form_by_voltage_equals_the_closed_form_by_force():
    times = np.linspace(0.0, 0.1, 41)
    by_voltage, samples = propagate_voltages(IDEAL, CapsuleState(), [12.0, 0.0, 6.0], [0.03, 0.03, 0.04], times)
    by_force, reference = propagate_piecewise(IDEAL, CapsuleState(), [1.25, 0.0, 0.625], [0.03, 0.03, 0.04],
                                              times)
    assert (by_voltage.x, by_voltage.xi) == (by_force.x, by_force.xi)
    assert np.array_equal(samples.x, reference.x) and np.isnan(reference.current).all()
    assert samples.current.tolist() == [1.0] * 12 + [0.0] * 12 + [0.5] * 17
    assert by_voltage.current == 0.5


def test_force_driven_calls_refuse_a_model_whose_force_depends_on_the_motion():
    with pytest.raises(ValueError, match='drive it by voltages'):
        propagate(EXTENDED, CapsuleState(), 1.0, 0.01)
    with pytest.raises(ValueError, match='drive it by voltages'):
        propagate_piecewise(EXTENDED, CapsuleState(), [1.0], [0.01])
    with pytest.raises(ValueError, match='give the on-voltage'):
        steady_state(EXTENDED, 0.05, 0.3, force=1.0)
    with pytest.raises(ValueError, match='use steady_state with amplitude'):
        steady_state_piecewise(EXTENDED, [1.0, 0.0], [0.02, 0.03])
    with pytest.raises(ValueError, match='not both'):
        steady_state(IDEAL, 0.05, 0.3, force=1.0, amplitude=12.0)
    with pytest.raises(ValueError, match='steps_per_period must be finite and >= 8'):
        steady_state(EXTENDED, 0.05, 0.3, steps_per_period=2)
    with pytest.raises(ValueError, match=r'voltages must be finite \(V\)'):
        propagate_voltages(EXTENDED, CapsuleState(), [math.nan], [0.01])


def test_the_simulator_runs_the_extended_model_at_its_steady_state_velocity():
    sim = Simulator(EXTENDED)
    sim.submit(ScheduleRequest(0, 0.001, [12.0] * 30 + [0.0] * 70, sequence=1))
    period_ns = 100_000_000
    sim.advance(200 * period_ns)  # the transient decays as 0.9 ** periods (the orbit's multiplier)
    x0 = sim.state.x
    result = sim.advance(280 * period_ns)
    velocity = (sim.state.x - x0) / (80 * period_ns * 1e-9)
    expected = steady_state(EXTENDED, 0.1, 0.3)
    assert expected.multiplier < 0.95
    assert velocity == pytest.approx(expected.velocity, rel=1e-7)
    # The state's force is the model's: it lags the voltage (the coil's time constant).
    rising = result.states.force[(result.states.voltage > 0) & (result.states.time_ns % period_ns < 1_000_000)]
    assert rising.size and np.all(rising < 0.5 * EXTENDED.F0)


# --- symmetries -------------------------------------------------------------------------------------

DUTIES = np.array([0.15, 0.3, 0.42])
PERIODS = np.array([0.05, 0.13])  # away from the resonances (the gradient shifts them)


def _symmetry_defect(params, amplitude=12.0):
    """max |V(tau) + V(1 - tau)| / max |V| over PERIODS x DUTIES."""
    periods = np.repeat(PERIODS, DUTIES.size)
    duties = np.tile(DUTIES, PERIODS.size)
    forward = steady_state_grid(params, periods, duties, amplitude=amplitude)
    mirrored = steady_state_grid(params, periods, 1.0 - duties, amplitude=amplitude)
    assert forward.converged.all() and mirrored.converged.all()
    return np.max(np.abs(forward.velocity + mirrored.velocity)) / np.max(np.abs(forward.velocity))


def test_central_symmetry_holds_with_coil_lag_when_the_force_is_linear_in_the_current():
    # tau' = 1 - tau is the complement drive; the coil equation is linear, so i' = 1 - i and
    # Fe' = F0 - Fe: the mirror image of the motion, as for the ideal model.
    assert _symmetry_defect(ModelParams(coil_time_constant=0.003)) <= 1e-7


def test_central_symmetry_holds_without_coil_lag_for_any_exponent():
    # The force is still a rectangle, of height F0 u^n.
    assert _symmetry_defect(ModelParams(force_exponent=1.7), amplitude=9.0) <= 1e-9


def test_central_symmetry_fails_with_coil_lag_and_a_nonlinear_force_law():
    # F0 (1 - i)^n is not F0 - F0 i^n: the complement drive is no mirror image.
    assert _symmetry_defect(ModelParams(coil_time_constant=0.003, force_exponent=1.5)) > 1e-2


def test_central_symmetry_fails_with_a_force_gradient_to_first_order_in_it():
    # The gradient acts only while the coil carries current, on the core's position: the mirror
    # image would need it during the off-time. The defect grows in proportion to the gradient.
    full = _symmetry_defect(ModelParams(force_gradient=40.0))
    half = _symmetry_defect(ModelParams(force_gradient=20.0))
    assert full > 3e-2
    assert full / half == pytest.approx(2.0, rel=0.15)


def test_reversing_voltage_and_gradient_mirrors_the_motion_exactly():
    # The robot seen in a mirror: x -> -x, xi -> -xi turns Fe into -Fe, which is the model with
    # the current and the gradient reversed (sign(i) |i|^n is odd): V(-U, -k) = -V(U, k).
    periods = np.repeat(PERIODS, DUTIES.size)
    duties = np.tile(DUTIES, PERIODS.size)
    forward = steady_state_grid(EXTENDED, periods, duties, amplitude=12.0)
    mirrored = steady_state_grid(EXTENDED.replace(force_gradient=-25.0), periods, duties, amplitude=-12.0)
    assert np.max(np.abs(forward.velocity + mirrored.velocity)) <= 1e-12 * np.max(np.abs(forward.velocity))


def test_scaling_force_friction_and_inverse_gradient_scales_the_velocity():
    # x, xi -> lambda x, lambda xi maps the model with (F0, mu, k) to (lambda F0, lambda mu, k / lambda):
    # an exact similarity, with coil lag and the exponent too.
    base = steady_state(EXTENDED, 0.08, 0.35)
    scaled = steady_state(EXTENDED.replace(F0=2.5, mu=0.58, force_gradient=12.5), 0.08, 0.35)
    assert scaled.velocity == pytest.approx(2.0 * base.velocity, rel=1e-9)
