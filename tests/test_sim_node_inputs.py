"""sim_node over DDS: bad schedules, run-time parameter changes, shutdown on SIGTERM and SIGHUP."""
import math
import signal

import numpy as np
import pytest
from std_srvs.srv import SetBool

from capsubot_msgs.msg import CapsuleState
from capsubot_msgs.srv import StepSimulation
from capsubot_sim.model import ModelParams
from test_sim_node_helpers import (
    MS,
    SimLink,
    best_effort,
    check_sampling,
    pwm,
    receive_all,
    schedule_msg,
    stamp_ns,
    start_sim,
)

BAD_SCHEDULES = [
    (dict(voltages=pwm(60, 42), step=0.002), 'step 0.002 s must equal the supply step'),
    (dict(voltages=[]), 'voltages is empty'),
    (dict(voltages=[12.0, math.nan, 0.0]), 'voltages[1] = nan is not finite'),
    (dict(voltages=[12.0, -5.0, 0.0]), 'voltages[1] = -5.0 V is outside the supply range'),
    (dict(voltages=[12.0, 0.0, 50.0]), 'voltages[2] = 50.0 V is outside the supply range 0..20 V'),
]


def test_bad_schedules_are_rejected_with_a_reason_and_the_run_goes_on(ros_client, tmp_path):
    sim = start_sim(tmp_path, publish_clock=True, real_time_factor=0.0, start_paused=True, end_time=1.0)
    try:
        link = SimLink(ros_client)
        ros_client.collect(CapsuleState, '/capsubot/state', best_effort(5000))
        link.send(schedule_msg(pwm(60, 42), sequence=1))
        link.wait_diagnostics(lambda d: d['accepted'] == '1', what='good schedule')
        for count, (fields, reason) in enumerate(BAD_SCHEDULES, start=1):
            link.send(schedule_msg(start_ns=300 * MS, sequence=1 + count, **fields))
            status = link.wait_diagnostics(lambda d, c=count: d['rejected'] == str(c), what=f'rejection {count}')
            assert f'schedule {1 + count} rejected' in status['last_rejection']
            assert reason in status['last_rejection'], status['last_rejection']
            assert status['level'] == 1 and reason in status['message']  # WARN
        assert status['accepted'] == '1' and status['pending'] == '1@0.000000000'
        assert link.call(SetBool, 'pause', SetBool.Request(data=False)).success
        link.wait_diagnostics(lambda d: d['end_reached'] == 'True', what='end_time')

        # environment change at run time: a slipperier rail
        assert [r.successful for r in link.set_parameters(**{'model.mu': 0.1})] == [True]
        rejected = link.set_parameters(**{'model.mu': -1.0})[0]
        assert not rejected.successful and 'model.mu' in rejected.reason
        rejected = link.set_parameters(step=0.002)[0]
        assert not rejected.successful and 'read-only' in rejected.reason
        rejected = link.set_parameters(real_time_factor=2000.0)[0]
        assert not rejected.successful
        stepped = link.call(StepSimulation, 'step', StepSimulation.Request(periods=10))
        # to the next boundary (1.02 s), then nine more periods of 60 ms
        assert stepped.success and stepped.sim_time.sec == 1 and stepped.sim_time.nanosec == 560 * MS
        bad_step = link.call(StepSimulation, 'step', StepSimulation.Request(periods=0))
        assert not bad_step.success and 'periods' in bad_step.message
        states = receive_all(ros_client, '/capsubot/state', 1561)
        assert sim.returncode is None
    finally:
        assert sim.stop(signal.SIGTERM) == 0
    assert 'rejected: step 0.002 s must equal' in sim.output()
    t = np.array([stamp_ns(s) for s in states])
    check_sampling(t, np.arange(0, 1561) * MS, minimum_fraction=0.9)
    for name in ('x', 'x_dot', 'xi', 'xi_dot', 'force', 'friction', 'voltage'):
        assert np.all(np.isfinite([getattr(s, name) for s in states])), name
    on = np.array([s.force > 0 for s in states])
    assert np.array_equal(on, (t // MS) % 60 < 42)  # the good schedule ran on throughout
    sliding = [s for s, ti in zip(states, t, strict=False) if ti > 1000 * MS and s.x_dot != 0.0]
    params = ModelParams()
    assert sliding and all(abs(s.friction) == pytest.approx(params.replace(mu=0.1).N, rel=1e-9) for s in sliding)
    assert all(abs(s.friction) <= params.N * (1 + 1e-9) for s, ti in zip(states, t, strict=False) if ti <= 1000 * MS)


def test_invalid_parameters_at_start_fail_with_the_range(tmp_path):
    sim = start_sim(tmp_path, **{'model.M': -1.0})
    sim.wait(timeout=30)
    assert sim.returncode == 2
    assert 'parameter model.M = -1.0: must be a double in 0.0001 .. 100 kg' in sim.output()


def test_sighup_from_a_closed_terminal_ends_a_running_simulation_cleanly(ros_client, tmp_path):
    """The terminal of `ros2 run capsubot_sim sim_node` closed: SIGHUP stops the simulation
    thread and the node as SIGINT does (exit 0), not by the signal's default action."""
    sim = start_sim(tmp_path, publish_clock=True, real_time_factor=1.0)
    ros_client.collect(CapsuleState, '/capsubot/state', best_effort(5000))
    assert len(receive_all(ros_client, '/capsubot/state', 100)) >= 100
    assert sim.stop(signal.SIGHUP) == 0, sim.output()[-2000:]
