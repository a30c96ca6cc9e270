"""sim_node over DDS: as-fast-as-possible simulated time, determinism, and real-time mode."""
import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool

from capsubot_msgs.msg import CapsuleState, Tracking
from support.processes import wait_for
from support.ros import client as ros_support
from test_sim_node_helpers import (
    MS,
    NS,
    SimLink,
    best_effort,
    check_sampling,
    frame_times,
    pwm,
    schedule_msg,
    stamp_ns,
    start_sim,
)

EXPERIMENT_S = 60.0
REPEAT_S = 10.0


def run_experiment(log_dir, seed: int, end_s: float):
    """An experiment (T = 60 ms, tau = 0.70, noisy tracking) as fast as possible up to end_s."""
    sim = start_sim(log_dir, publish_clock=True, real_time_factor=0.0, start_paused=True,
                    end_time=end_s, tracking_noise=1e-4, seed=seed)
    client = ros_support.TestClient(f'experiment_{seed}')
    try:
        link = SimLink(client)
        client.collect(Clock, '/clock', best_effort(20000))
        raw_frames = client.collect_serialized(Tracking, '/capsubot/tracking', best_effort(20000))
        link.send(schedule_msg(pwm(60, 42), start_ns=0))
        link.wait_diagnostics(lambda d: d['pending'] == '1@0.000000000', what='schedule queued')
        started = time.monotonic()
        response = link.call(SetBool, 'pause', SetBool.Request(data=False))
        assert response.success, response.message
        status = link.wait_diagnostics(lambda d: d['end_reached'] == 'True', timeout=120, what='end of run')
        wall_s = time.monotonic() - started
        expected = int(end_s * 240) + 1
        try:  # a loaded machine may still be delivering the backlog
            wait_for(lambda: len(raw_frames) >= expected, 20, what='all frames')
        except TimeoutError:
            pass
        tracking = [deserialize_message(data, Tracking) for _, data in list(raw_frames)]
        clock = [m.clock.sec * NS + m.clock.nanosec for m in client.messages('/clock')]
        frames = {stamp_ns(f): (f.housing, f.core) for f in tracking}
        stamps = [stamp_ns(f) for f in tracking]
    finally:
        client.close()
        assert sim.stop() == 0
    print(f'{end_s:g} s of simulated time in {wall_s:.2f} s of wall time '
          f'(achieved {status["real_time_factor_achieved"]}x at the end)')
    return clock, stamps, frames, status


def test_sixty_second_experiment_finishes_with_a_monotonic_clock_and_is_reproducible(tmp_path):
    clock, stamps, frames, status = run_experiment(tmp_path / 'first', seed=11, end_s=EXPERIMENT_S)
    assert status['sim_time'] == '60.000000000' and status['paused'] == 'True'
    assert clock[-1] == int(EXPERIMENT_S * NS)
    assert all(b >= a for a, b in zip(clock, clock[1:], strict=False)), '/clock went backwards'
    assert all(t % (5 * MS) == 0 for t in clock)  # advanced in whole 5 ms chunks
    # As fast as possible, the frames come in a burst that a Python subscriber on a
    # loaded machine cannot always take in full (best effort drops the rest).
    check_sampling(stamps, frame_times(EXPERIMENT_S), minimum_fraction=0.5)
    housing = [frames[t][0] for t in stamps]
    span_s = (stamps[-1] - stamps[0]) / NS
    assert span_s > EXPERIMENT_S / 4, 'the frames received cover too little of the run'
    assert (housing[-1] - housing[0]) / span_s > 0.0065  # moving at about 8.3 mm/s

    _, again_stamps, again_frames, _ = run_experiment(tmp_path / 'second', seed=11, end_s=REPEAT_S)
    check_sampling(again_stamps, frame_times(REPEAT_S), minimum_fraction=0.5)
    both = sorted(set(frames) & set(again_frames))
    assert len(both) >= 0.3 * len(frame_times(REPEAT_S))
    assert [frames[t] for t in both] == [again_frames[t] for t in both]  # bit for bit


def test_real_time_mode_follows_the_wall_clock(ros_client, tmp_path):
    sim = start_sim(tmp_path, publish_clock=False)
    try:
        link = SimLink(ros_client)
        # Serialized, decoded afterwards: a subscriber that decodes 1 000 messages a second
        # in Python falls behind on a loaded machine (in the CI run of stop 16 it had taken
        # none of the schedule's samples 0.6 s after the schedule started).
        raw_states = ros_client.collect_serialized(CapsuleState, '/capsubot/state', best_effort(5000))
        link.wait_diagnostics(lambda d: d['mode'] == 'real_time', what='running')
        # 1.9-2.0 s ahead, on a 100 ms mark: it arrives in time even on a loaded machine.
        start_ns = (time.time_ns() // (100 * MS) + 20) * (100 * MS)
        link.send(schedule_msg(pwm(60, 42), start_ns=start_ns))
        link.wait_diagnostics(lambda d: d['active_sequence'] == '1', what='schedule running')
        wait_for(lambda: raw_states and stamp_ns(deserialize_message(raw_states[-1][1], CapsuleState))
                 >= start_ns + 600 * MS, 20, what='0.6 s of samples after the schedule started')
        taken = list(raw_states)
        # The simulator's own clock against this one, from a status (1 Hz, not backlogged).
        status = link.wait_diagnostics(lambda d: 0 <= time.time() - float(d['sim_time']) < 1.5, 10,
                                       what='a status whose sim_time is the wall clock')
        paused = link.call(SetBool, 'pause', SetBool.Request(data=True))
    finally:
        assert sim.stop() == 0
    assert not paused.success and 'publish_clock' in paused.message
    received = np.array([r for r, _ in taken])
    states = [deserialize_message(data, CapsuleState) for _, data in taken]
    t = np.array([stamp_ns(s) for s in states])
    assert np.all(t % MS == 0)  # the 1 kHz grid of the wall clock
    age_s = received - t / NS  # how far this process lags, on a loaded machine seconds
    print(f'samples were {np.median(age_s) * 1e3:.1f} ms old when received (median), {age_s.max():.3f} s at most; '
          f'the simulator published them {status["state_lateness_p99_ms"]} ms late (p99)')
    assert np.all(age_s > 0), 'a sample arrived before its stamp: the simulator ran ahead of the wall clock'
    assert received[-1] - received[0] > 0.5
    on = np.array([s.force > 0 for s in states])
    after = t >= start_ns
    assert after.sum() > 100
    assert not on[~after].any()
    assert np.array_equal(on[after], ((t[after] - start_ns) // MS) % 60 < 42)


def test_a_simulator_with_use_sim_time_follows_another_clock_and_publishes_none(ros_client, tmp_path):
    """Several robots, one clock: the follower starts at the first /clock it gets and
    advances up to the latest one, never beyond (its samples' stamps), with no /clock of its own."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    sim = start_sim(tmp_path, publish_clock=False, use_sim_time=True)
    try:
        link = SimLink(ros_client)
        ros_client.collect(CapsuleState, '/capsubot/state',
                           QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        clock = ros_client.publisher(Clock, '/clock', best_effort(1))
        link.wait_diagnostics(lambda d: d['mode'] == 'following_clock', what='following')
        start = 50 * NS  # the owner has run for 50 s already
        # A schedule that comes before the first /clock waits for it (then starts on time).
        link.send(schedule_msg(pwm(60, 42), start_ns=start + 500 * MS))
        time.sleep(0.2)
        for k in range(200):  # 1 s of the owner's clock in 5 ms steps
            clock.publish(Clock(clock=Time(sec=(start + k * 5 * MS) // NS,
                                           nanosec=(start + k * 5 * MS) % NS)))
            time.sleep(0.005)
        last = start + 199 * 5 * MS
        wait_for(lambda: ros_client.messages('/capsubot/state')
                 and stamp_ns(ros_client.messages('/capsubot/state')[-1]) == last, 10,
                 what='caught up with the clock')
        time.sleep(0.3)  # no /clock comes: it must not run on
        states = ros_client.messages('/capsubot/state')
        publishers = ros_client.node.get_publishers_info_by_topic('/clock')
        paused = link.call(SetBool, 'pause', SetBool.Request(data=True))
    finally:
        assert sim.stop() == 0
    t = np.array([stamp_ns(s) for s in states])
    assert t[0] >= start and t[-1] == last, (t[0], t[-1])
    assert np.all(np.diff(t) == MS), 'every 1 kHz sample from the first clock on, none beyond'
    assert [p.node_name for p in publishers] == [ros_client.node.get_name()], 'no second /clock'
    assert not paused.success and 'clock owner' in paused.message
    on = np.array([s.force > 0 for s in states])
    after = t >= start + 500 * MS
    assert not on[~after].any() and after.sum() > 400
    assert np.array_equal(on[after], ((t[after] - start - 500 * MS) // MS) % 60 < 42)
