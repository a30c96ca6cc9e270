"""Simulator (no ROS): schedule acceptance, validation, timing of changes, force mapping."""
import dataclasses
import math

import numpy as np
import pytest

from capsubot_sim.model import CapsuleState, ModelParams
from capsubot_sim.simulator import NS_PER_S, ScheduleRequest, Simulator, SupplySettings, seconds_to_ns

MS = 1_000_000
PWM_60 = [12.0] * 42 + [0.0] * 18  # T = 60 ms, tau = 0.70 at 12 V on the 1 ms grid
PWM_100_30 = [12.0] * 30 + [0.0] * 70  # T = 100 ms, tau = 0.30


def request(voltages, start_ns=0, sequence=1, step=0.001, enabled=True):
    return ScheduleRequest(start_ns=start_ns, step=step, voltages=voltages,
                           output_enabled=enabled, sequence=sequence)


def run(sim, duration_ns, chunk_ns=10 * MS):
    """Advance in chunks; concatenated state and tracking samples."""
    parts = []
    end = sim.time_ns + duration_ns
    while sim.time_ns < end:
        parts.append(sim.advance(min(end, sim.time_ns + chunk_ns)))
    states = {name: np.concatenate([getattr(p.states, name) for p in parts])
              for name in ('time_ns', 'x', 'x_dot', 'xi', 'xi_dot', 'force', 'friction', 'voltage', 'stuck')}
    tracking = {name: np.concatenate([getattr(p.tracking, name) for p in parts])
                for name in ('time_ns', 'housing', 'core')}
    return states, tracking


def test_no_schedule_means_no_force_and_the_robot_rests():
    sim = Simulator()
    states, _ = run(sim, 200 * MS)
    assert np.all(states['force'] == 0.0) and np.all(states['voltage'] == 0.0)
    assert np.all(states['x'] == 0.0) and np.all(states['stuck'])


@pytest.mark.parametrize('req', [request([0.0] * 10), request([], enabled=False),
                                 request(PWM_60, enabled=False)])
def test_zeros_or_output_off_means_no_force(req):
    sim = Simulator()
    assert sim.submit(req).accepted
    states, _ = run(sim, 200 * MS)
    assert np.all(states['force'] == 0.0)
    assert np.all(states['x'] == 0.0)
    assert sim.output_enabled == req.output_enabled


def test_force_is_proportional_to_voltage_below_nominal():
    params = ModelParams(nominal_voltage=12.0)
    sim = Simulator(params)
    sim.submit(request([12.0, 6.0, 3.0, 0.0]))
    states, _ = run(sim, 4 * MS)
    assert states['voltage'][:4].tolist() == [12.0, 6.0, 3.0, 0.0]
    assert states['force'][:4] == pytest.approx([params.F0, params.F0 / 2, params.F0 / 4, 0.0])


def test_schedule_applies_from_its_start_time_on_the_step_grid():
    sim = Simulator()
    start = 37 * MS
    assert sim.submit(request(PWM_60, start_ns=start)).start_ns == start
    states, _ = run(sim, 200 * MS)
    t = states['time_ns']
    on = states['force'] > 0
    assert not on[t < start].any()
    # from start: on for 42 ms, off for 18 ms, repeated
    phase = ((t[t >= start] - start) // MS) % 60
    assert np.array_equal(on[t >= start], phase < 42)


def test_change_at_a_period_boundary_continues_the_motion():
    sim = Simulator()
    sim.submit(request(PWM_60, sequence=1))
    sim.submit(request(PWM_100_30, start_ns=600 * MS, sequence=2))
    states, _ = run(sim, 1000 * MS, chunk_ns=7 * MS)
    t, force = states['time_ns'], states['force']
    before, after = t < 600 * MS, t >= 600 * MS
    assert np.array_equal(force[before] > 0, (t[before] // MS) % 60 < 42)
    assert np.array_equal(force[after] > 0, ((t[after] - 600 * MS) // MS) % 100 < 30)
    assert sim.active_sequence == 2
    # no jump in the state at the change: continuous positions
    i = np.searchsorted(t, 600 * MS)
    assert abs(states['x'][i] - states['x'][i - 1]) < 1e-3
    # the same motion as one simulation that never changed until 600 ms
    reference = Simulator()
    reference.submit(request(PWM_60))
    reference.advance(600 * MS)
    assert states['x'][i] == pytest.approx(reference.state.x, abs=1e-12)


def test_repeating_the_same_schedule_at_a_boundary_changes_nothing():
    one = Simulator()
    one.submit(request(PWM_60))
    one.advance(1200 * MS)
    two = Simulator()
    two.submit(request(PWM_60, sequence=1))
    two.submit(request(PWM_60, start_ns=600 * MS, sequence=2))
    two.advance(1200 * MS)
    for name in ('x', 'x_dot', 'xi', 'xi_dot'):
        assert getattr(two.state, name) == pytest.approx(getattr(one.state, name), abs=1e-12)


def test_late_schedule_starts_at_the_next_boundary_of_the_running_one():
    sim = Simulator()
    sim.submit(request(PWM_60, sequence=1))
    sim.advance(75 * MS)
    result = sim.submit(request(PWM_100_30, start_ns=10 * MS, sequence=2))
    assert result.accepted and result.late
    assert result.start_ns == 120 * MS
    assert 'in the past' in result.reason and 'boundary' in result.reason
    states, _ = run(sim, 200 * MS)
    t, on = states['time_ns'], states['force'] > 0
    assert np.array_equal(on[t < 120 * MS], (t[t < 120 * MS] // MS) % 60 < 42)
    assert np.array_equal(on[t >= 120 * MS], ((t[t >= 120 * MS] - 120 * MS) // MS) % 100 < 30)


def test_late_schedule_with_nothing_running_starts_now():
    sim = Simulator()
    sim.advance(33 * MS + 5)
    result = sim.submit(request(PWM_60, start_ns=0))
    assert result.late and result.start_ns == 33 * MS + 5
    assert 'no schedule running' in result.reason


def test_late_output_off_takes_effect_at_once_not_at_the_next_boundary():
    sim = Simulator()
    sim.submit(request(PWM_60, sequence=1))
    sim.advance(75 * MS)
    result = sim.submit(ScheduleRequest(start_ns=70 * MS, step=0.001, voltages=[],
                                        output_enabled=False, sequence=2))
    assert result.accepted and result.late and result.start_ns == 75 * MS
    assert 'at once' in result.reason
    states, _ = run(sim, 200 * MS)
    assert np.all(states['force'][states['time_ns'] > 75 * MS] == 0.0)


def test_newer_schedule_supersedes_pending_ones_starting_later():
    sim = Simulator()
    sim.submit(request(PWM_60, start_ns=100 * MS, sequence=1))
    sim.submit(request(PWM_60, start_ns=200 * MS, sequence=2))
    result = sim.submit(request(PWM_100_30, start_ns=150 * MS, sequence=3))
    assert result.superseded == (2,)
    assert sim.pending == ((1, 100 * MS), (3, 150 * MS))


def test_step_within_one_nanosecond_is_accepted():
    sim = Simulator()
    assert sim.submit(request(PWM_60, step=0.001 + 0.4e-9)).accepted


@pytest.mark.parametrize('req, words', [
    (request(PWM_60, step=0.002), ['step', '0.002']),
    (request(PWM_60, step=0.001 + 3e-9), ['step']),
    (request(PWM_60, step=math.nan), ['step']),
    (request([]), ['empty']),
    (request([12.0, math.nan, 0.0]), ['voltages[1] = nan is not finite']),
    (request([12.0, math.inf]), ['voltages[1]', 'not finite']),
    (request([12.0, -5.0]), ['voltages[1]', '-5.0', '0..20']),
    (request([12.0, 25.0]), ['voltages[1]', '25.0', '0..20']),
])
def test_bad_schedules_are_rejected_and_change_nothing(req, words):
    sim = Simulator(seed=3)
    sim.submit(request(PWM_60, sequence=1))
    sim.advance(50 * MS)
    reference = Simulator(seed=3)
    reference.submit(request(PWM_60, sequence=1))
    reference.advance(50 * MS)

    result = sim.submit(dataclasses.replace(req, sequence=9, start_ns=60 * MS))
    assert not result.accepted and result.start_ns is None
    for word in words:
        assert word in result.reason
    assert sim.pending == () and sim.active_sequence == 1
    got, expected = sim.advance(300 * MS), reference.advance(300 * MS)
    assert np.array_equal(got.states.x, expected.states.x)
    assert np.array_equal(got.states.force, expected.states.force)
    assert np.all(np.isfinite(got.states.x))


def test_voltages_within_tolerance_are_output_at_the_range_limits():
    sim = Simulator(supply=SupplySettings(max_voltage=20.0, voltage_tolerance=1e-3))
    assert sim.submit(request([-5e-4, 20.0005, 12.0])).accepted
    states, _ = run(sim, 3 * MS)
    assert states['voltage'][:3].tolist() == [0.0, 20.0, 12.0]


def test_model_change_takes_effect_from_the_next_advance():
    params = ModelParams()
    sim = Simulator(params)
    sim.submit(request(PWM_60))
    sim.advance(500 * MS)
    slippery = params.replace(mu=0.1)
    sim.set_params(slippery)
    states, _ = run(sim, 500 * MS)
    sliding = ~states['stuck'] & (states['x_dot'] != 0.0)
    assert sliding.any()
    assert np.abs(states['friction'][sliding]) == pytest.approx(slippery.N, rel=1e-12)


def test_reset_returns_to_the_initial_state_and_time_runs_on():
    start = CapsuleState(x=0.25)
    sim = Simulator(initial_state=start)
    sim.submit(request(PWM_60))
    sim.advance(300 * MS)
    assert sim.state.x != 0.25
    sim.reset()
    assert sim.state == start and sim.time_ns == 300 * MS
    states, _ = run(sim, 60 * MS)
    assert states['time_ns'][0] == 301 * MS
    assert abs(states['x'][0] - 0.25) < 1e-3


def test_boundary_after_follows_the_running_and_pending_schedules():
    sim = Simulator()
    assert sim.boundary_after(3) == 3 * MS  # nothing running: one step per period
    sim.submit(request(PWM_60))
    sim.submit(request(PWM_100_30, start_ns=150 * MS, sequence=2))
    sim.advance(10 * MS)
    assert sim.boundary_after(1) == 60 * MS
    assert sim.boundary_after(2) == 120 * MS
    assert sim.boundary_after(3) == 150 * MS  # the pending start is a boundary
    assert sim.boundary_after(4) == 250 * MS
    with pytest.raises(ValueError, match='periods'):
        sim.boundary_after(0)


def test_advance_backwards_is_an_error_and_zero_advance_returns_nothing():
    sim = Simulator()
    sim.advance(5 * MS)
    with pytest.raises(ValueError, match='already'):
        sim.advance(4 * MS)
    assert len(sim.advance(5 * MS).states) == 0
    assert seconds_to_ns(0.06) == 60 * MS and NS_PER_S == 10**9


def test_supply_settings_validate_with_the_field_name():
    with pytest.raises(ValueError, match='max_voltage'):
        SupplySettings(max_voltage=math.nan)
    sim = Simulator()
    with pytest.raises(ValueError, match='step'):
        sim.set_supply(SupplySettings(step=0.002))
