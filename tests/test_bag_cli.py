"""`capsubot record`, `capsubot sweep` and `capsubot analyze` as a user runs them."""
from __future__ import annotations

import json
import math
import subprocess
import threading
import time

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from capsubot_bag import rosbag2
from capsubot_msgs.msg import PwmCommand, Tracking, VoltageSchedule
from support.processes import NodeProcess, executable, wait_for
from support.ros.fake_driver import FakeDriver

CAPSUBOT = str(executable('capsubot_bringup', 'capsubot'))


def test_record_writes_only_the_chosen_topics(tmp_path, ros_client):
    wanted = ros_client.publisher(String, '/cli/wanted', 10)
    other = ros_client.publisher(String, '/cli/other', 10)
    bag = tmp_path / 'bag'
    with NodeProcess([CAPSUBOT, 'record', '-o', str(bag), '--topics', '/cli/wanted'],
                     tmp_path / 'record.log') as record:
        ros_client.wait_for_subscribers(wanted, timeout=30.0)
        for i in range(10):
            wanted.publish(String(data=f'w{i}'))
            other.publish(String(data=f'o{i}'))
        time.sleep(0.5)
        assert record.stop() == 0, record.output()
    topics = {t['topic_metadata']['name']: t['message_count']
              for t in rosbag2.read_metadata(bag)['topics_with_message_count']}
    assert topics == {'/cli/wanted': 10}
    assert other.get_subscription_count() == 0


def test_record_on_simulated_time_stamps_with_it_and_keeps_clock(tmp_path, ros_client):
    clock = ros_client.publisher(Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    chosen = ros_client.publisher(String, '/cli/simtimed', 10)
    bag = tmp_path / 'bag'

    def tick(seconds):
        message = Clock()
        message.clock.sec = seconds
        clock.publish(message)
    with NodeProcess([CAPSUBOT, 'record', '-o', str(bag), '--topics', '/cli/simtimed', '--sim-time'],
                     tmp_path / 'record.log') as record:
        ros_client.wait_for_subscribers(chosen, timeout=30.0)
        wait_for(lambda: clock.get_subscription_count() >= 1, 30.0, what='the recorder on /clock')
        chosen.publish(String(data='before any clock'))
        time.sleep(0.5)
        for second in range(700, 704):
            tick(second)
            time.sleep(0.2)
            chosen.publish(String(data=str(second)))
            time.sleep(0.1)
        assert record.stop() == 0, record.output()
    stamps = {m.topic: [] for m in rosbag2.read_messages(bag)}
    for message in rosbag2.read_messages(bag):
        stamps[message.topic].append(message.log_time * 1e-9)
    assert set(stamps) == {'/cli/simtimed', '/clock'}, '/clock is recorded without being asked for'
    assert all(700.0 <= t < 705.0 for t in stamps['/cli/simtimed']), stamps['/cli/simtimed']
    assert len(stamps['/cli/simtimed']) == 5 and stamps['/cli/simtimed'][0] == 700.0, \
        'the message before the first /clock is kept, stamped with it'


def test_record_refuses_bad_settings_and_names_them(tmp_path):
    result = subprocess.run([CAPSUBOT, 'record', '-o', str(tmp_path / 'bag'), '--max-bag-size', '10'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'max_bag_size' in result.stderr
    assert not (tmp_path / 'bag').exists()


def test_play_replays_a_recording(tmp_path, ros_client):
    bag = tmp_path / 'bag'
    with rosbag2.BagWriter(bag) as writer:
        writer.add_topic(rosbag2.TopicMetadata('/cli/played', 'std_msgs/msg/String'))
        for i in range(5):
            writer.write('/cli/played', bytes(serialize_message(String(data=f'p{i}'))), 10 ** 18 + i * 10 ** 8)
    subscription = ros_client.collect(String, '/cli/played', 10)
    resume = ros_client.node.create_client(Trigger, '/player/resume')
    with NodeProcess([CAPSUBOT, 'play', str(bag), '--playback-rate', '4', '--start-paused'],
                     tmp_path / 'play.log') as play:
        wait_for(lambda: subscription.get_publisher_count() > 0, 30.0, what='the player')
        assert resume.wait_for_service(timeout_sec=30.0)
        future = resume.call_async(Trigger.Request())
        wait_for(future.done, 10.0, what='resume')
        assert play.wait(30.0) == 0, play.output()
    assert [m.data for m in ros_client.messages('/cli/played')] == [f'p{i}' for i in range(5)]


def test_sweep_publishes_each_point_kept_alive_then_stops(tmp_path, ros_client):
    ros_client.collect(PwmCommand, '/capsubot/pwm', 100)
    FakeDriver(ros_client)
    sweep = subprocess.run(
        [CAPSUBOT, 'sweep', '--period', '0.08', '--duties', '0.2:0.4:0.1', '--amplitude', '6',
         '--dwell', '0.5', '--keepalive-rate', '20'],
        capture_output=True, text=True, timeout=60)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    assert '3 points, 1.5 s in all' in sweep.stdout
    wait_for(lambda: any(m.amplitude == 0.0 for m in ros_client.messages('/capsubot/pwm')), 5.0,
             what='the stop command')
    received = [(m.period, round(m.duty, 9), m.amplitude) for m in ros_client.messages('/capsubot/pwm')]
    order = [point for i, point in enumerate(received) if i == 0 or received[i - 1] != point]
    assert order == [(0.08, 0.2, 6.0), (0.08, 0.3, 6.0), (0.08, 0.4, 6.0), (0.08, 0.4, 0.0)]
    for point in order[:3]:
        assert received.count(point) >= 3, 're-published while held (keep-alive)'


def test_sweep_dwells_in_simulated_seconds_with_sim_time(tmp_path, ros_client):
    """/clock runs 10 times faster than the wall clock here: dwells follow it."""
    ros_client.collect(PwmCommand, '/capsubot/pwm', 100)
    FakeDriver(ros_client)
    clock = ros_client.publisher(Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    stop = threading.Event()

    def tick():
        sim_ns = 500 * 10 ** 9
        while not stop.is_set():
            sim_ns += 50_000_000
            message = Clock()
            message.clock.sec, message.clock.nanosec = divmod(sim_ns, 10 ** 9)
            clock.publish(message)
            time.sleep(0.005)
    thread = threading.Thread(target=tick)
    thread.start()
    try:
        sweep = subprocess.run(
            [CAPSUBOT, 'sweep', '--duty', '0.3', '--periods', '0.06,0.09', '--amplitude', '6',
             '--dwell', '3', '--sim-time'], capture_output=True, text=True, timeout=60)
    finally:
        stop.set()
        thread.join()
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    assert '6 simulated s in all' in sweep.stdout
    messages = ros_client.messages('/capsubot/pwm')
    firsts = {}
    for message in messages:
        firsts.setdefault((message.period, message.amplitude), message.header.stamp)
    starts = [firsts[(0.06, 6.0)], firsts[(0.09, 6.0)], firsts[(0.09, 0.0)]]
    seconds = [stamp.sec + stamp.nanosec * 1e-9 for stamp in starts]
    assert 500.0 < seconds[0] < 600.0, 'stamped with simulated time'
    assert seconds[1] - seconds[0] == pytest.approx(3.0, abs=0.3)
    assert seconds[2] - seconds[1] == pytest.approx(3.0, abs=0.3)


def test_a_sweep_stops_when_the_driver_latches_and_names_the_lost_points(ros_client):
    driver = FakeDriver(ros_client, latch_when=lambda command: round(command.duty, 9) == 0.3)
    sweep = subprocess.run(
        [CAPSUBOT, 'sweep', '--period', '0.08', '--duties', '0.2:0.5:0.1', '--amplitude', '6',
         '--dwell', '0.5'], capture_output=True, text=True, timeout=60)
    assert sweep.returncode == 1, sweep.stdout + sweep.stderr
    assert ('lost point 2/4 (T 0.08 s, tau 0.3, U 6 V): driver_node is not active (fault): '
            'latched: watchdog') in sweep.stdout
    assert 're-arm it with `capsubot driver activate`' in sweep.stdout
    assert 'not run: points 3-4' in sweep.stdout and 'point 3/4' not in sweep.stdout.split('lost')[0]
    commands = driver.received()
    assert commands[-1].amplitude == 0.0, 'it ends with a stop'
    assert not any(round(c.duty, 9) == 0.4 for c in commands), 'nothing after the loss'


def test_a_sweep_stops_at_a_rejected_point_and_does_not_start_against_a_latched_driver(ros_client):
    def reject(command):
        return 'period 0.08 s beyond max_period 0.07 s' if round(command.duty, 9) == 0.4 else ''
    FakeDriver(ros_client, reject_when=reject)
    plan = ['--period', '0.08', '--duties', '0.2:0.5:0.1', '--amplitude', '6', '--dwell', '0.3']
    sweep = subprocess.run([CAPSUBOT, 'sweep', *plan], capture_output=True, text=True, timeout=60)
    assert sweep.returncode == 1, sweep.stdout + sweep.stderr
    assert 'lost point 3/4 (T 0.08 s, tau 0.4, U 6 V): driver_node rejected the command: period' in sweep.stdout
    assert 'not run: point 4' in sweep.stdout and 're-arm' not in sweep.stdout


def test_sweep_refuses_to_start_against_a_driver_that_is_not_active(ros_client):
    driver = FakeDriver(ros_client)
    driver.state, driver.stop_reason = 'fault', 'latched: link lost'
    driver._publish(None, '')
    sweep = subprocess.run([CAPSUBOT, 'sweep', '--period', '0.08', '--duties', '0.2,0.3', '--amplitude', '6',
                            '--dwell', '0.3'], capture_output=True, text=True, timeout=60)
    assert sweep.returncode == 1, sweep.stdout + sweep.stderr
    assert 'driver_node is not active (fault): latched: link lost: nothing swept' in sweep.stdout
    assert all(c.amplitude == 0.0 for c in driver.received())


def test_sweep_in_lockstep_commands_at_exact_instants_and_the_driver_runs_them(tmp_path, ros_client):
    """Against a lockstep simulator the sweep takes part: its commands are stamped on the
    keep-alive grid of simulated time, each point exactly its dwell after the one before, and
    the driver turns each into a schedule (none started late), however busy the machine."""
    from capsubot_common import ros_topics, topics
    ros_client.collect(PwmCommand, '/capsubot/pwm', ros_topics.qos_profile(topics.COMMANDS))
    ros_client.collect(VoltageSchedule, '/capsubot/schedule', ros_topics.qos_profile(topics.SCHEDULE_QUEUE))
    nodes = [NodeProcess.node('capsubot_sim', 'sim_node', tmp_path, parameters={
                 'publish_clock': True, 'real_time_factor': 0.0, 'pacing': 'lockstep',
                 'lockstep_participants': ['/driver_node', '/sweep'], 'state_rate': 100.0}),
             NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, parameters={
                 'backend': 'sim', 'autostart': True, 'use_sim_time': True,
                 'schedule_lead_time': 0.1, 'command_timeout': 1.0})]
    for node in nodes:
        node.start()
    try:
        sweep = subprocess.run(
            [CAPSUBOT, 'sweep', '--duty', '0.3', '--periods', '0.06,0.09', '--amplitude', '6',
             '--dwell', '1', '--sim-time'], capture_output=True, text=True, timeout=120)
        assert sweep.returncode == 0, sweep.stdout + sweep.stderr
        assert 'lockstep, from' in sweep.stdout
        wait_for(lambda: any(not s.output_enabled and s.reason == 'stop'
                             for s in ros_client.messages('/capsubot/schedule')), 30,
                 what='the final stop scheduled')
    finally:
        for node in nodes:
            node.stop()
    def nanoseconds(stamp) -> int:
        return stamp.sec * 10 ** 9 + stamp.nanosec
    schedules = ros_client.messages('/capsubot/schedule')
    driven = [s for s in schedules if s.output_enabled]
    assert [s.period for s in driven] == [0.06, 0.09], [s.period for s in driven]
    stop = next(s for s in schedules if not s.output_enabled and s.reason == 'stop')
    stamps = [nanoseconds(s.header.stamp) for s in (*driven, stop)]
    assert stamps[1] - stamps[0] == 10 ** 9 and stamps[2] - stamps[1] == 10 ** 9, stamps
    assert all(n % 100_000_000 == 0 for n in stamps), 'on the 10 Hz keep-alive grid'
    assert all(nanoseconds(s.start_time) - nanoseconds(s.header.stamp) >= 100_000_000 for s in driven), \
        'each starts no earlier than its schedule_lead_time after its command'
    log = ''.join(node.output() for node in nodes)
    assert ' late: ' not in log and 'latched' not in log, log[-2000:]


def test_sweep_refuses_a_bad_plan():
    result = subprocess.run([CAPSUBOT, 'sweep', '--period', '0.1', '--duties', '0.5,1.5',
                             '--amplitude', '6', '--dwell', '1'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'duty 1.5' in result.stderr


def _stamp(message, t):
    message.sec, message.nanosec = int(math.floor(t)), int(round((t - math.floor(t)) * 1e9))


def test_analyze_prints_a_json_report_and_writes_its_files(tmp_path):
    bag = tmp_path / 'bag'
    velocities = {0.2: -0.004, 0.4: -0.006, 0.6: 0.005, 0.8: 0.003}
    with rosbag2.BagWriter(bag) as writer:
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'))
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule'))
        t, x = 10.0, 0.0
        for sequence, (duty, velocity) in enumerate(velocities.items(), start=1):
            schedule = VoltageSchedule(sequence=sequence, step=0.001, output_enabled=True, requested_period=0.1,
                                       requested_duty=duty, amplitude=12.0, period=0.1, duty=duty,
                                       on_steps=int(duty * 100), reason='command')
            _stamp(schedule.start_time, t)
            writer.write('/capsubot/schedule', bytes(serialize_message(schedule)), int(t * 1e9))
            for k in range(200):
                tracking = Tracking(housing=x + velocity * k * 0.01, core=0.0)
                _stamp(tracking.header.stamp, t + k * 0.01)
                writer.write('/capsubot/tracking', bytes(serialize_message(tracking)), int((t + k * 0.01) * 1e9))
            x += velocity * 2.0
            t += 2.0
    out = tmp_path / 'analysis'
    result = subprocess.run([CAPSUBOT, 'analyze', str(bag), '--json', '--out', str(out), '--settle', '0.2',
                             '--no-model'], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    measured = [row['velocity_m_s'] for row in report['stretches']]
    assert measured == pytest.approx(list(velocities.values()), abs=1e-9)
    assert report['sweeps'][0]['kind'] == 'duty' and report['sweeps'][0]['fit'] is not None
    assert json.loads((out / 'report.json').read_text()) == report
    assert (out / 'stretches.csv').exists() and (out / 'timeline.png').exists()
    missing = subprocess.run([CAPSUBOT, 'analyze', str(tmp_path / 'nothing')], capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 1 and 'nothing' in missing.stderr
