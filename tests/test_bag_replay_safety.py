"""`capsubot play` into a live suite: the recorded commands and the driver's own topics are
never replayed by default; replaying them is explicit and refused while a driver runs."""
from __future__ import annotations

import subprocess
import time

import pytest
from geometry_msgs.msg import Twist
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from capsubot_bag import rosbag2
from capsubot_msgs.msg import PwmCommand, SupplyState
from support.processes import INSTALL, NodeProcess, wait_for

CAPSUBOT = str(INSTALL / 'capsubot_bringup' / 'lib' / 'capsubot_bringup' / 'capsubot')
T0 = 1_700_000_000_000_000_000
TOPICS = {
    '/cmd_vel': ('geometry_msgs/msg/Twist', lambda i: Twist()),
    '/capsubot/pwm': ('capsubot_msgs/msg/PwmCommand',
                      lambda i: PwmCommand(period=0.06, duty=0.7, amplitude=12.0)),
    '/capsubot/supply_state': ('capsubot_msgs/msg/SupplyState',
                               lambda i: SupplyState(output_enabled=True, state='active')),
    '/other': ('std_msgs/msg/String', lambda i: String(data=f'o{i}')),
}


@pytest.fixture
def bag(tmp_path):
    path = tmp_path / 'bag'
    with rosbag2.BagWriter(path) as writer:
        for topic, (type_name, _) in TOPICS.items():
            writer.add_topic(rosbag2.TopicMetadata(topic, type_name, [rosbag2.qos_profile()]))
        for i in range(20):
            for offset, (topic, (_, make)) in enumerate(TOPICS.items()):
                writer.write(topic, bytes(serialize_message(make(i))), T0 + i * 50_000_000 + offset)
    return path


def play(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CAPSUBOT, 'play', *args], capture_output=True, text=True, timeout=60)


def collect_all(ros_client):
    ros_client.collect(Twist, '/cmd_vel')
    ros_client.collect(PwmCommand, '/capsubot/pwm')
    ros_client.collect(SupplyState, '/capsubot/supply_state')
    ros_client.collect(String, '/other')


def test_play_does_not_replay_commands_or_driver_topics_by_default(bag, ros_client):
    collect_all(ros_client)
    result = play(str(bag), '--delay', '3.0')  # time for this test's subscriptions to match
    assert result.returncode == 0, result.stderr
    assert 'not replaying the command and driver topics' in result.stdout + result.stderr
    wait_for(lambda: len(ros_client.messages('/other')) == 20, 10, what='the other topic')
    for topic in ('/cmd_vel', '/capsubot/pwm', '/capsubot/supply_state'):
        assert ros_client.messages(topic) == [], topic


def test_asking_for_a_command_topic_needs_the_explicit_option(bag):
    result = play(str(bag), '--topics', '/capsubot/pwm')
    assert result.returncode == 2  # refused parameters
    assert '/capsubot/pwm: command or driver topics are replayed only with' in result.stderr


def test_with_commands_replays_them_when_no_driver_runs(bag, ros_client):
    collect_all(ros_client)
    result = play(str(bag), '--with-commands', '--delay', '3.0')
    assert result.returncode == 0, result.stderr
    wait_for(lambda: len(ros_client.messages('/capsubot/pwm')) == 20, 10, what='replayed commands')


def test_with_commands_is_refused_while_a_driver_runs(bag, ros_client, tmp_path):
    collect_all(ros_client)
    driver = NodeProcess.node('capsubot_driver', 'driver_node', tmp_path,
                              parameters={'backend': 'sim', 'autostart': True}).start()
    try:
        wait_for(lambda: 'driver_node' in ros_client.node.get_node_names(), 30, what='the driver')
        result = play(str(bag), '--with-commands')
        assert result.returncode == 2
        assert 'replay_commands refused: driver_node is running' in result.stderr
        time.sleep(0.2)
        assert ros_client.messages('/capsubot/pwm') == []
    finally:
        driver.stop()
