"""Simulator (no ROS): sample grids, tracking, noise, determinism, agreement with the steady state."""
import numpy as np
import pytest

from capsubot_sim.model import CapsuleState, ModelParams, steady_state, steady_state_piecewise
from capsubot_sim.sampling import SampleGrid
from capsubot_sim.simulator import ScheduleRequest, Simulator, TrackingSettings

MS = 1_000_000
PWM_60 = [12.0] * 42 + [0.0] * 18


def simulator(**kwargs):
    sim = Simulator(**kwargs)
    sim.submit(ScheduleRequest(start_ns=0, step=0.001, voltages=PWM_60, sequence=1))
    return sim


def collect(sim, ends):
    """Advance through the given end times; concatenated arrays."""
    parts = [sim.advance(end) for end in ends]
    return ({k: np.concatenate([getattr(p.states, k) for p in parts]) for k in ('time_ns', 'x', 'xi', 'force')},
            {k: np.concatenate([getattr(p.tracking, k) for p in parts]) for k in ('time_ns', 'housing', 'core')})


def test_grids_are_exact_instants_of_the_rates():
    states, tracking = collect(simulator(), [1000 * MS])
    assert np.array_equal(states['time_ns'], np.arange(0, 1001) * MS)
    assert np.array_equal(tracking['time_ns'], (np.arange(0, 241) * 10**9) // 240)


def test_chunking_neither_drops_nor_repeats_samples_and_keeps_the_motion():
    rng = np.random.default_rng(0)
    ends = np.cumsum(rng.integers(1, 9 * MS, size=400))
    ends = ends[ends < 1500 * MS].tolist() + [1500 * MS]
    chunked_states, chunked_tracking = collect(simulator(tracking=TrackingSettings(noise=1e-4), seed=5), ends)
    whole_states, whole_tracking = collect(simulator(tracking=TrackingSettings(noise=1e-4), seed=5), [1500 * MS])
    assert np.array_equal(chunked_states['time_ns'], whole_states['time_ns'])
    assert np.array_equal(chunked_tracking['time_ns'], whole_tracking['time_ns'])
    assert np.array_equal(chunked_states['force'], whole_states['force'])
    np.testing.assert_allclose(chunked_states['x'], whole_states['x'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(chunked_tracking['housing'], whole_tracking['housing'], rtol=0, atol=1e-12)


def test_same_seed_and_inputs_give_identical_tracking():
    ends = [k * 5 * MS for k in range(1, 201)]
    _, first = collect(simulator(tracking=TrackingSettings(noise=2e-4), seed=42), ends)
    _, second = collect(simulator(tracking=TrackingSettings(noise=2e-4), seed=42), ends)
    _, other = collect(simulator(tracking=TrackingSettings(noise=2e-4), seed=43), ends)
    assert np.array_equal(first['housing'], second['housing'])
    assert np.array_equal(first['core'], second['core'])
    assert not np.array_equal(first['housing'], other['housing'])


def test_tracking_is_marker_positions_plus_gaussian_noise():
    sigma = 1e-3
    offsets = dict(housing_marker_offset=0.01, core_marker_offset=-0.02)
    states, plain = collect(simulator(), [20_000 * MS])
    _, exact = collect(simulator(tracking=TrackingSettings(**offsets)), [20_000 * MS])
    _, noisy = collect(simulator(tracking=TrackingSettings(**offsets, noise=sigma), seed=1), [20_000 * MS])
    # frames at whole milliseconds (every 25 ms) coincide with state samples
    common, in_states, in_frames = np.intersect1d(states['time_ns'], plain['time_ns'], return_indices=True)
    assert len(common) == 801
    np.testing.assert_array_equal(plain['housing'][in_frames], states['x'][in_states])
    np.testing.assert_array_equal(plain['core'][in_frames], states['x'][in_states] + states['xi'][in_states])
    np.testing.assert_allclose(exact['housing'], plain['housing'] + 0.01, rtol=0, atol=1e-15)
    np.testing.assert_allclose(exact['core'], plain['core'] - 0.02, rtol=0, atol=1e-15)
    housing_noise = noisy['housing'] - exact['housing']
    core_noise = noisy['core'] - exact['core']
    assert len(housing_noise) == 4801
    assert np.std(housing_noise) == pytest.approx(sigma, rel=0.05)
    assert np.std(core_noise) == pytest.approx(sigma, rel=0.05)
    assert abs(np.mean(housing_noise)) < 4 * sigma / np.sqrt(len(housing_noise))
    assert abs(np.corrcoef(housing_noise, core_noise)[0, 1]) < 0.06


@pytest.mark.parametrize('period_steps, on_steps', [(60, 42), (100, 70)])
def test_average_velocity_matches_the_steady_state(period_steps, on_steps):
    """The paper's Figs. 5 and 6 schedules: V over whole periods after the transient."""
    params = ModelParams()
    sim = Simulator(params)
    sim.submit(ScheduleRequest(0, 0.001, [12.0] * on_steps + [0.0] * (period_steps - on_steps), sequence=1))
    period_ns = period_steps * MS
    sim.advance(150 * period_ns)  # the transient decays within ~100 periods
    x0 = sim.state.x
    sim.advance(250 * period_ns)
    velocity = (sim.state.x - x0) / (100 * period_ns * 1e-9)
    expected = steady_state_piecewise(params, [params.F0, 0.0],
                                      [on_steps * 1e-3, (period_steps - on_steps) * 1e-3])
    assert expected.converged
    assert velocity == pytest.approx(expected.velocity, rel=1e-9)
    assert expected.velocity == pytest.approx(
        steady_state(params, period_steps * 1e-3, on_steps / period_steps).velocity, rel=1e-9)


def test_initial_state_is_where_the_robot_starts():
    start = CapsuleState(x=0.5, x_dot=0.0, xi=0.002, xi_dot=0.0)
    sim = Simulator(initial_state=start)
    result = sim.advance(MS)
    assert result.states.x[0] == 0.5 and result.states.xi[0] == 0.002


def test_grid_is_exact_at_wall_clock_magnitudes():
    start = 1_797_285_764_594_260_806  # ns since the epoch
    grid = SampleGrid(240.0, start)
    times = grid.take_until(start + 10**9)
    assert len(times) == 240
    assert np.all(times >= start) and np.all(times <= start + 10**9)
    for t in times.tolist():  # every time is floor(k * 1e9 / 240), k = ceil(t * 240 / 1e9)
        assert t == -(-t * 240 // 10**9) * 10**9 // 240
    assert np.all(np.diff(times) >= 4_166_666)
    with pytest.raises(ValueError, match='rate'):
        SampleGrid(0.0, 0)
