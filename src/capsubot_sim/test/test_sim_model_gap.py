"""The gap-dependent force law and inductance (issue 18): the reluctance form and back-EMF.

Fe = F0 sign(i) |i|^n (g0 / (g0 - xi))^2 (F0 at xi = 0 and the nominal
current), tau(xi) di/dt = u - i - i tau'(xi) xi_dot with tau(xi) =
coil_time_constant (1 - beta + beta g0 / (g0 - xi)). Checked against the
independent fixed-step integrator (fixed_step.py), scipy's solve_ivp
(capsubot_sim.model.reference) and the integrator's own order of accuracy.
"""
import math

import numpy as np
import pytest

import fixed_step
from capsubot_sim.model import CapsuleState, ModelParams, propagate_voltages, steady_state
from capsubot_sim.model.reference import reference_steady_state

# An 8 mm gap at rest, the core's travel between stops 4 mm either side (a 4 mm residual gap),
# the force ~ i^2 as for a plain reluctance actuator, half the inductance the gap's.
GAP = ModelParams(stop_backward=0.004, stop_forward=0.004, coil_time_constant=0.002, force_exponent=2.0,
                  air_gap=0.008, inductance_gap_share=0.5)
GAP_CONSTANT_L = GAP.replace(inductance_gap_share=0.0)
GAP_NO_LAG = GAP_CONSTANT_L.replace(coil_time_constant=0.0)


def test_the_gap_law_is_f0_at_rest_and_grows_as_the_gap_closes():
    times = np.linspace(0.0, 0.03, 301)
    _, samples = propagate_voltages(GAP_NO_LAG, CapsuleState(), [12.0], [0.03], times)
    expected = GAP.F0 * (GAP.air_gap / (GAP.air_gap - samples.xi)) ** 2
    np.testing.assert_allclose(samples.force, expected, rtol=1e-14)
    assert samples.force[0] == GAP.F0 and samples.force.max() > 3.0 * GAP.F0  # near the 4 mm residual gap
    _, half = propagate_voltages(GAP_NO_LAG, CapsuleState(), [6.0], [0.001], [0.0])
    assert half.force[0] == pytest.approx(GAP.F0 * 0.25, rel=1e-15)  # ~ i^2
    assert not GAP_NO_LAG.closed_form and GAP_NO_LAG.force_at_voltage(12.0) == GAP.F0


@pytest.mark.parametrize('changes, message', [
    ({'air_gap': 0.008, 'stop_forward': 0.004, 'force_gradient': 10.0}, 'alternative force laws'),
    ({'air_gap': 0.008}, 'needs a forward stop short of it'),
    ({'air_gap': 0.008, 'stop_forward': 0.008}, r'0 < stop_forward < air_gap'),
    ({'inductance_gap_share': 0.3}, 'needs the air gap it depends on'),
    ({'inductance_gap_share': 1.0, 'air_gap': 0.008, 'stop_forward': 0.004}, r'must lie in \[0, 1\)'),
    ({'restitution': 1.5}, r'restitution must lie in \[0, 1\], got 1\.5'),
    ({'stop_backward': -0.001}, r'stop_backward must lie in \[0, 1\] m'),
    ({'air_gap': math.nan}, 'air_gap must lie in'),
])
def test_invalid_gap_and_stop_parameters_name_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        ModelParams(**changes)


def test_back_emf_follows_an_independent_integration_of_the_flux_linkage():
    """Over pieces in which the core swings and hits its stops, the current and the motion of the
    engine and of the fixed-step integrator agree; with back-EMF the current differs from that of
    a constant inductance (by several per cent), where the core moves."""
    voltages, durations = [12.0, 0.0, 12.0, 0.0], [0.02, 0.03, 0.015, 0.02]
    final, samples = propagate_voltages(GAP, CapsuleState(), voltages, durations, np.linspace(0.0, 0.085, 86))
    y = fixed_step.run(fixed_step.pack(GAP), np.array(voltages) / 12.0, np.array(durations), np.zeros(5), 1e-6,
                       fixed_step.new_figures())
    assert final.current == pytest.approx(y[4], abs=1e-9)
    assert final.x == pytest.approx(y[0], abs=1e-9 * GAP.velocity_scale * 0.085)
    assert final.xi == pytest.approx(y[2], abs=1e-9 * GAP.F0 / GAP.c)
    _, constant = propagate_voltages(GAP_CONSTANT_L, CapsuleState(), voltages, durations,
                                     np.linspace(0.0, 0.085, 86))
    assert np.max(np.abs(samples.current - constant.current)) > 0.03


@pytest.mark.parametrize('params', [GAP, GAP_CONSTANT_L, GAP_NO_LAG], ids=['back-EMF', 'constant L', 'no lag'])
@pytest.mark.parametrize('period, duty', [(0.1, 0.7), (0.15, 0.5)])
def test_the_steady_orbit_of_the_gap_law_is_periodic_for_the_fixed_step_integrator(params, period, duty):
    result = steady_state(params, period, duty)
    assert result.converged and result.contact_time > 0.0
    orbit = result.orbit
    y, distance = fixed_step.pwm_periods(params, period, duty, 1,
                                         [0.0, orbit.x_dot, orbit.xi, orbit.xi_dot, orbit.current], step=1e-5)
    assert abs(distance[0] / period - result.velocity) <= 1e-8 * params.velocity_scale
    assert y[4] == pytest.approx(orbit.current, abs=1e-9)


def test_the_back_emf_steady_state_agrees_with_solve_ivp():
    result = steady_state(GAP, 0.1, 0.7)
    reference = reference_steady_state(GAP, 0.1, 0.7)
    assert result.converged and reference.converged
    assert abs(result.velocity - reference.velocity) <= 1e-8 * GAP.velocity_scale


def test_the_integrator_keeps_its_order_with_the_gap_law_and_back_emf():
    default = steady_state(GAP, 0.12, 0.6)
    coarse = steady_state(GAP, 0.12, 0.6, steps_per_period=30)
    fine = steady_state(GAP, 0.12, 0.6, steps_per_period=240)
    error = abs(default.velocity - fine.velocity)
    assert error <= 1e-8 * GAP.velocity_scale
    assert abs(coarse.velocity - fine.velocity) >= 12.0 * error
