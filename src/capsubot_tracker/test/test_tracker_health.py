"""The detection-rate rule (health.RateRequirement) against the controller's velocity
estimate on the exact model: why 4 positions per PWM period, and the health counters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from capsubot_tracker.health import RateRequirement, TrackerHealth

PERIOD = 0.030  # s: the shortest period the controller uses
ON_STEPS = 21   # of 30 ms steps: tau = 0.7


@pytest.fixture(scope='module')
def fast_period_run():
    """Housing position (m) at 20 kHz of the exact model at T = 30 ms from rest for 5 s, and
    its average velocity (m/s) from 3 s to 4.98 s: 66 whole periods, boundary to boundary."""
    from capsubot_sim.simulator import ScheduleRequest, Simulator

    simulator = Simulator(state_rate=20_000.0)
    volts = [simulator.supply.max_voltage] * ON_STEPS + [0.0] * (30 - ON_STEPS)
    simulator.submit(ScheduleRequest(start_ns=0, step=0.001, voltages=volts))
    states = simulator.advance(5_000_000_000).states
    start, stop = (int(np.flatnonzero(states.time_ns == t)[0]) for t in (3_000_000_000, 4_980_000_000))
    velocity = (states.x[stop] - states.x[start]) / 1.98
    return states.time_ns * 1e-9, states.x, velocity


def estimated_velocities(run, rate: float) -> np.ndarray:
    """The controller's estimate (1 s window) fed with housing positions at `rate` (Hz) from
    3 s on (the robot settled), at every sample from 4.2 s on."""
    from capsubot_controller.closed_loop import VelocityEstimator

    times, housing, _ = run
    estimator = VelocityEstimator(window=1.0)
    estimator.set_schedule(PERIOD, 0.0)
    estimates = []
    for t in np.arange(3.0 + 0.37 / rate, 5.0, 1.0 / rate):
        estimator.add(float(t), float(np.interp(t, times, housing)))
        if t > 4.2:
            estimates.append(estimator.velocity())
    return np.array(estimates)


def worst_error(run, per_period: float) -> float:
    """Largest relative error of the estimate with per_period positions per PWM period."""
    estimates = estimated_velocities(run, per_period / PERIOD)
    assert np.all(np.isfinite(estimates))
    return float(np.max(np.abs(estimates / run[2] - 1.0)))


def test_aliasing_falls_with_positions_per_period_and_four_keep_it_under_a_third_percent(fast_period_run):
    # Rates not commensurate with the period are the bad case (3.6, 4.8, 7.2 per period:
    # 120, 160, 240 Hz); a whole number per period (4: 133 Hz) samples each period alike.
    errors = {n: worst_error(fast_period_run, n) for n in (2.1, 3.6, 4.0, 4.8, 7.2)}
    assert errors[2.1] < 0.01                       # still an estimate, but ~0.5 % off
    assert max(errors[3.6], errors[4.0], errors[4.8], errors[7.2]) < 0.003
    assert errors[7.2] < errors[3.6] / 2 < errors[2.1] / 2
    assert errors[4.0] < 1e-4


def test_the_requirement_is_four_per_shortest_period_by_default():
    requirement = RateRequirement()
    assert (requirement.shortest_period, requirement.samples_per_period) == (0.030, 4.0)
    assert requirement.minimum_rate == pytest.approx(4 / 0.030)
    with pytest.raises(ValueError, match=r'samples_per_period must be in \[2, 1000\]'):
        RateRequirement(samples_per_period=1.5)


def test_rates_come_from_the_stamps_not_the_clock():
    health = TrackerHealth(RateRequirement(shortest_period=0.1, samples_per_period=4.0), window=1.0)
    assert health.statistics().rate_ok is None
    for k in range(100):  # 50 Hz of stamps, the core found in every other frame
        health.accepted(k * 20_000_000, True, k % 2 == 0, 0.001, 0.0002)
    statistics = health.statistics()
    assert statistics.frame_rate == pytest.approx(50.0) and statistics.tracking_rate == pytest.approx(25.0)
    assert statistics.rate_ok is False and math.isclose(statistics.minimum_rate, 40.0)
    assert statistics.rate_message() == ('25.0 positions/s of 50.0 frames/s (housing found in 100.0 %, '
                                         'core in 50.0 %): below the 40 /s that a velocity estimate over '
                                         'whole PWM periods needs')
