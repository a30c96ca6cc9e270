"""sim_node in its own process over DDS: the paper's Figs. 5 and 6 and schedule changes.

The average velocity from the tracking topic must agree with the library's
steady state on the same quantised schedule within 1 %.
"""
import time

import numpy as np
import pytest
from std_srvs.srv import SetBool, Trigger

from capsubot_msgs.msg import CapsuleState, Tracking
from capsubot_msgs.srv import StepSimulation
from capsubot_sim.model import ModelParams, steady_state_piecewise
from test_sim_node_helpers import (
    MS,
    NS,
    SimLink,
    best_effort,
    check_sampling,
    frame_times,
    pwm,
    receive_all,
    schedule_msg,
    stamp_ns,
    start_sim,
)


def resume(link: SimLink) -> None:
    response = link.call(SetBool, 'pause', SetBool.Request(data=False))
    assert response.success, response.message


@pytest.mark.parametrize('period_steps, on_steps, end_s, window_start_s', [
    (60, 42, 6.0, 3.0),     # Fig. 5: T = 60 ms, tau = 0.70
    (100, 70, 12.0, 6.0),   # Fig. 6: T = 100 ms, tau = 0.70
])
def test_tracking_velocity_matches_the_steady_state(ros_client, tmp_path, period_steps, on_steps,
                                                    end_s, window_start_s):
    sim = start_sim(tmp_path, publish_clock=True, real_time_factor=10.0, start_paused=True, end_time=end_s)
    try:
        link = SimLink(ros_client)
        ros_client.collect(Tracking, '/capsubot/tracking', best_effort(5000))
        link.send(schedule_msg(pwm(period_steps, on_steps), start_ns=0))
        link.wait_diagnostics(lambda d: d['pending'] == '1@0.000000000', what='schedule queued')
        resume(link)
        link.wait_diagnostics(lambda d: d['end_reached'] == 'True', timeout=60, what='end_time')
        frames = receive_all(ros_client, '/capsubot/tracking', int(end_s * 240) + 1)
    finally:
        assert sim.stop() == 0
    t = np.array([stamp_ns(f) for f in frames])
    housing = np.array([f.housing for f in frames])
    check_sampling(t, frame_times(end_s), minimum_fraction=0.9)
    period_ns = period_steps * MS
    on_boundaries = np.flatnonzero((t % period_ns == 0) & (t >= window_start_s * NS))
    first, last = on_boundaries[0], on_boundaries[-1]
    assert t[last] - t[first] >= 0.5 * (end_s - window_start_s) * NS  # whole periods, most of the window
    velocity = (housing[last] - housing[first]) / ((t[last] - t[first]) / NS)

    params = ModelParams()
    expected = steady_state_piecewise(params, [params.F0, 0.0],
                                      [on_steps * 1e-3, (period_steps - on_steps) * 1e-3])
    assert expected.converged
    assert velocity == pytest.approx(expected.velocity, rel=0.01)


def test_changes_apply_at_period_boundaries_late_ones_at_the_next(ros_client, tmp_path):
    """A at 0, B from A's boundary at 600 ms; C sent late starts at B's next boundary."""
    sim = start_sim(tmp_path, publish_clock=True, real_time_factor=5.0, start_paused=True,
                    end_time=0.95, x0=0.1)
    try:
        link = SimLink(ros_client)
        ros_client.collect(CapsuleState, '/capsubot/state', best_effort(5000))
        # one at a time: the schedule topic keeps only the latest (depth 1)
        link.send(schedule_msg(pwm(60, 42), start_ns=0, sequence=1))
        link.wait_diagnostics(lambda d: d['accepted'] == '1', what='first schedule')
        link.send(schedule_msg(pwm(100, 30), start_ns=600 * MS, sequence=2))
        link.wait_diagnostics(lambda d: d['pending'] == '1@0.000000000 2@0.600000000', what='two schedules')
        resume(link)
        ended = link.wait_diagnostics(lambda d: d['end_reached'] == 'True', what='end_time')
        assert ended['active_sequence'] == '2' and ended['period'] == '0.100000000'

        link.send(schedule_msg(pwm(60, 42), start_ns=100 * MS, sequence=3))
        late = link.wait_diagnostics(lambda d: d['late'] == '1', what='late schedule')
        assert 'in the past' in late['last_late'] and 'started at 1.000000000 s' in late['last_late']
        assert late['level'] == 1 and 'late' in late['message']  # WARN
        time.sleep(1.5)  # the 1 s periodic status came since: still WARN (held for 5 s)
        held = link.diagnostics()
        assert held['level'] == 1 and held['message'] == late['message'], held
        stepped = link.call(StepSimulation, 'step', StepSimulation.Request(periods=2))
        assert stepped.success, stepped.message
        assert stepped.sim_time.sec == 1 and stepped.sim_time.nanosec == 60 * MS

        reset = link.call(Trigger, 'reset', Trigger.Request())
        assert reset.success
        after_reset = link.call(StepSimulation, 'step', StepSimulation.Request(periods=1))
        assert after_reset.sim_time.sec == 1 and after_reset.sim_time.nanosec == 120 * MS
        states = receive_all(ros_client, '/capsubot/state', 1121)
    finally:
        assert sim.stop() == 0
    t = np.array([stamp_ns(s) for s in states])
    on = np.array([s.force > 0 for s in states])
    check_sampling(t, np.arange(0, 1121) * MS, minimum_fraction=0.9)
    assert np.all(np.isfinite([s.x for s in states]))
    a, b, c = t < 600 * MS, (t >= 600 * MS) & (t < 1000 * MS), (t >= 1000 * MS) & (t < 1060 * MS)
    assert np.array_equal(on[a], (t[a] // MS) % 60 < 42)
    assert np.array_equal(on[b], ((t[b] - 600 * MS) // MS) % 100 < 30)
    assert np.array_equal(on[c], ((t[c] - 1000 * MS) // MS) % 60 < 42)
    forces = {round(s.force, 12) for s in states}
    assert forces == {0.0, 1.25}
    # the robot starts at x0, moves, and is back near x0 after the reset at 1.06 s
    x = np.array([s.x for s in states])
    assert np.all(np.abs(x[t < 10 * MS] - 0.1) < 1e-3)
    assert np.all(np.abs(x[(t > 900 * MS) & (t < 1060 * MS)] - 0.1) > 1e-3)
    after_reset = x[t > 1060 * MS]
    assert len(after_reset) and np.all(np.abs(after_reset - 0.1) < 1e-3)
