"""Issue 6 replay: the `player` node publishes a bag at the recorded intervals over playback_rate,
with topic filters, a start offset, /clock, pause/resume by service, from a bag or a bare .mcap."""
from __future__ import annotations

import signal
import statistics
import sys
import time

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger

from capsubot_bag import rosbag2
from support.processes import NodeProcess, wait_for

T0 = 1_700_000_000_000_000_000
STEP = 100_000_000  # ns between messages of a topic
COUNT = 12


@pytest.fixture
def bag(tmp_path):
    """/replay/a at 0, 0.1, ... s and /replay/b 50 ms after each; a is best effort."""
    path = tmp_path / 'bag'
    with rosbag2.BagWriter(path) as writer:
        writer.add_topic(rosbag2.TopicMetadata('/replay/a', 'std_msgs/msg/String', [
            rosbag2.qos_profile(history='unknown', depth=0, reliability='best_effort')]))
        writer.add_topic(rosbag2.TopicMetadata('/replay/b', 'std_msgs/msg/String', [rosbag2.qos_profile()]))
        for i in range(COUNT):
            writer.write('/replay/a', bytes(serialize_message(String(data=f'a{i}'))), T0 + i * STEP)
            writer.write('/replay/b', bytes(serialize_message(String(data=f'b{i}'))), T0 + i * STEP + STEP // 2)
    return path


def _call(ros_client, service: str) -> Trigger.Response:
    client = ros_client.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=30.0), service
    future = client.call_async(Trigger.Request())
    wait_for(future.done, 10.0, what=f'{service} reply')
    return future.result()


def _player(tmp_path, bag, **parameters) -> NodeProcess:
    return NodeProcess.node('capsubot_bag', 'player', tmp_path,
                            parameters={'bag': str(bag), 'start_paused': True, **parameters})


def _subscribe(ros_client):
    best_effort = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
    a = ros_client.collect(String, '/replay/a', best_effort)
    b = ros_client.collect(String, '/replay/b', 50)
    return a, b


def _arrivals(ros_client, topic):
    with ros_client.lock:
        return [(stamp, message.data) for stamp, message in ros_client.received[topic]]


def test_rate_filter_and_offset(tmp_path, ros_client, bag):
    subscription, _ = _subscribe(ros_client)
    with _player(tmp_path, bag, playback_rate=2.0, topics=['/replay/a'], start_offset=0.3) as player:
        wait_for(lambda: subscription.get_publisher_count() > 0, 30.0, what='player publisher')
        assert _call(ros_client, '/player/resume').success
        assert player.wait(30.0) == 0, player.output()
    arrivals = _arrivals(ros_client, '/replay/a')
    assert [data for _, data in arrivals] == [f'a{i}' for i in range(3, COUNT)], 'from the offset on'
    assert _arrivals(ros_client, '/replay/b') == [], 'filtered out'
    intervals = [later - earlier for (earlier, _), (later, _) in zip(arrivals, arrivals[1:], strict=False)]
    assert statistics.median(intervals) == pytest.approx(0.05, abs=0.02), intervals
    span = arrivals[-1][0] - arrivals[0][0]
    assert span == pytest.approx((COUNT - 4) * 0.05, rel=0.3), span


def test_bare_mcap_with_clock_and_pause(tmp_path, ros_client, bag):
    a, b = _subscribe(ros_client)
    ros_client.collect(Clock, '/clock', QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    with _player(tmp_path, bag / 'bag_0.mcap', playback_rate=1.0, clock=True, clock_frequency=50.0) as player:
        wait_for(lambda: a.get_publisher_count() > 0 and b.get_publisher_count() > 0, 30.0,
                 what='player publishers')
        assert _call(ros_client, '/player/resume').success
        wait_for(lambda: len(ros_client.messages('/replay/b')) >= 4, 10.0, what='first messages')
        assert _call(ros_client, '/player/pause').success
        time.sleep(0.2)
        during_pause = len(ros_client.messages('/replay/b'))
        paused_clock = ros_client.messages('/clock')[-1].clock
        time.sleep(0.6)
        assert len(ros_client.messages('/replay/b')) == during_pause, 'nothing while paused'
        latest = ros_client.messages('/clock')[-1].clock
        assert (latest.sec, latest.nanosec) == (paused_clock.sec, paused_clock.nanosec), 'bag time stands still'
        assert not _call(ros_client, '/player/pause').success, 'already paused'
        assert _call(ros_client, '/player/resume').success
        assert player.wait(30.0) == 0, player.output()
    # The player exits once this reader acknowledged the last /replay/b; the client's
    # executor may still be taking it.
    wait_for(lambda: len(ros_client.messages('/replay/b')) >= COUNT, 5.0, what='every /replay/b')
    assert [m.data for m in ros_client.messages('/replay/b')] == [f'b{i}' for i in range(COUNT)]
    assert [m.data for m in ros_client.messages('/replay/a')] == [f'a{i}' for i in range(COUNT)]
    times = [m.clock.sec * 10 ** 9 + m.clock.nanosec for m in ros_client.messages('/clock')]
    assert times == sorted(times) and len(times) > 20
    assert T0 <= times[0] and times[-1] <= T0 + COUNT * STEP


def test_loop_replays_again(tmp_path, ros_client, bag):
    a, _ = _subscribe(ros_client)
    with _player(tmp_path, bag, playback_rate=10.0, loop=True, topics=['/replay/b']) as player:
        wait_for(lambda: ros_client.node.count_publishers('/replay/b') > 0, 30.0, what='player publisher')
        assert _call(ros_client, '/player/resume').success
        wait_for(lambda: len(ros_client.messages('/replay/b')) > 2 * COUNT, 20.0, what='a second pass')
        assert player.stop() == 0
    received = [m.data for m in ros_client.messages('/replay/b')]
    assert received[:2 * COUNT] == [f'b{i}' for i in range(COUNT)] * 2


SUBSCRIBER = """
import sys, time, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('stopped_subscriber')
subscription = node.create_subscription(String, '/replay/b', lambda _: None, 50)
while subscription.get_publisher_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
print('matched', flush=True)
while True:
    rclpy.spin_once(node, timeout_sec=0.05)
"""


def test_a_reliable_subscriber_that_never_acknowledges_delays_the_exit_boundedly_and_is_named(
        tmp_path, ros_client, bag):
    """The player waits for every reliable subscriber to acknowledge the last message before
    it exits, but a frozen one (SIGSTOP: its DDS threads stop too) costs at most 2 s and is
    reported by topic, not waited for forever."""
    subscriber = NodeProcess([sys.executable, '-c', SUBSCRIBER], tmp_path / 'subscriber.log').start()
    try:
        with _player(tmp_path, bag, topics=['/replay/b']) as player:
            wait_for(lambda: 'matched' in subscriber.output(), 30.0, what='the subscriber matched')
            time.sleep(1.0)  # the player's side of the match completes as well
            subscriber.send_signal(signal.SIGSTOP)
            assert _call(ros_client, '/player/resume').success
            started = time.monotonic()
            assert player.wait(30.0) == 0, player.output()
            elapsed = time.monotonic() - started
        assert 'not acknowledged by every subscriber within 2.0 s: /replay/b' in player.output()
        assert elapsed >= (COUNT - 1) * STEP * 1e-9 + 2.0, 'replay, then the whole bounded wait'
    finally:
        subscriber.send_signal(signal.SIGCONT)
        subscriber.stop()
