"""A model map holds the model's evaluation (issue 18): long-run averages where no steady state converges."""
import numpy as np
import pytest

from capsubot_controller import velocity_map as vm
from capsubot_sim.model import ModelParams, evaluate_grid


def test_points_without_a_periodic_steady_state_hold_the_long_run_average():
    model = ModelParams(coil_time_constant=0.004, force_gradient=-40.0)
    built = vm.build(model, vm.MapGrid(period_min=0.050, period_max=0.052, step=0.001))
    at = np.flatnonzero((built.period_steps == 50) & (built.on_steps == 20))[0]  # T = 50 ms, tau = 0.4
    assert built.converged[at] and built.velocity[at] == pytest.approx(-1.87196e-3, abs=5e-9)
    assert built.source['averaged'] >= 1
    expected = evaluate_grid(model, built.period, built.duty, max_periods=vm.MAP_MAX_PERIODS,
                             retry_from_rest=False, average_blocks=vm.MAP_AVERAGE_BLOCKS,
                             block_periods=vm.MAP_BLOCK_PERIODS)
    # Unknown only where the model gives no velocity: it diverges or leaves its validity.
    np.testing.assert_array_equal(built.converged, expected.usable)
    assert np.all(expected.status[~built.converged] == 'infeasible')
    np.testing.assert_array_equal(built.velocity, np.where(expected.usable, expected.velocity, np.nan))


def test_a_map_with_end_stops_knows_every_point():
    model = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0, stop_backward=0.004,
                        stop_forward=0.006)
    built = vm.build(model, vm.MapGrid(period_min=0.120, period_max=0.121, step=0.001))
    assert built.converged.all() and np.all(np.isfinite(built.velocity))
    assert built.source['outside_force_law'] == 0
