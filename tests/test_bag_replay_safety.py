"""`capsubot play` into a live suite: the recorded commands and the driver's own topics are
never replayed by default; replaying them is explicit, and refused (or stopped) while the
graph has a node that subscribes to a command topic or publishes a driver topic, whatever
its name and namespace: a renamed or namespaced driver on the emulated supply never sees a
replayed command (its output stays off at the instrument) nor a replayed supply state."""
from __future__ import annotations

import re
import subprocess
import time

import pytest
from geometry_msgs.msg import Twist
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from capsubot_bag import rosbag2
from capsubot_msgs.msg import PwmCommand, SupplyState
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import INSTALL, NodeProcess, executable, ros_args, wait_for
from support.ros.driver_session import OBSERVED, scpi_parameters

CAPSUBOT = str(INSTALL / 'capsubot_bringup' / 'lib' / 'capsubot_bringup' / 'capsubot')
DRIVER = str(executable('capsubot_driver', 'driver_node'))
T0 = 1_700_000_000_000_000_000
TOPICS = {
    '/cmd_vel': ('geometry_msgs/msg/Twist', lambda i: Twist()),
    '/capsubot/pwm': ('capsubot_msgs/msg/PwmCommand',
                      lambda i: PwmCommand(period=0.06, duty=0.7, amplitude=12.0)),
    '/capsubot/supply_state': ('capsubot_msgs/msg/SupplyState',
                               lambda i: SupplyState(output_enabled=True, state='active')),
    '/other': ('std_msgs/msg/String', lambda i: String(data=f'o{i}')),
}


def write_bag(path, namespace: str = ''):
    """20 messages on each of TOPICS, under `namespace` (a recording of that robot)."""
    with rosbag2.BagWriter(path) as writer:
        for topic, (type_name, _) in TOPICS.items():
            writer.add_topic(rosbag2.TopicMetadata(namespace + topic, type_name,
                                                   [rosbag2.qos_profile()]))
        for i in range(20):
            for offset, (topic, (_, make)) in enumerate(TOPICS.items()):
                writer.write(namespace + topic, bytes(serialize_message(make(i))),
                             T0 + i * 50_000_000 + offset)
    return path


@pytest.fixture
def bag(tmp_path):
    return write_bag(tmp_path / 'bag')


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


def test_with_commands_replays_them_when_nothing_would_take_them(bag, ros_client):
    # Only the supply states are watched: a subscriber of the commands would be refused.
    ros_client.collect(SupplyState, '/capsubot/supply_state')
    result = play(str(bag), '--with-commands', '--delay', '3.0')
    assert result.returncode == 0, result.stderr
    assert "'/capsubot/pwm': 20" in result.stdout + result.stderr  # the player's count
    assert "'/cmd_vel': 20" in result.stdout + result.stderr
    wait_for(lambda: len(ros_client.messages('/capsubot/supply_state')) == 20, 10,
             what='replayed supply states')


@pytest.mark.parametrize('node_name, namespace', [
    (None, None), ('psu', None), (None, '/rail1'), ('psu', '/rail1')])
def test_with_commands_is_refused_while_any_driver_runs_whatever_its_name(
        tmp_path, ros_client, node_name, namespace):
    """A live driver on the emulated supply, under any name and namespace; the bag recorded
    that very robot: the replay is refused, its output never goes on at the instrument, and
    its supply_state topic carries only its own states."""
    bag = write_bag(tmp_path / 'bag', namespace or '')
    driver_name = f'{namespace or ""}/{node_name or "driver_node"}'
    state_topic = f'{namespace or ""}/capsubot/supply_state'
    ros_client.collect(SupplyState, state_topic, OBSERVED)
    with SupplyEmulator(tmp_path) as emulator:
        driver = NodeProcess([DRIVER, *ros_args(scpi_parameters(emulator, autostart=True),
                                                node_name=node_name, namespace=namespace)],
                             tmp_path / 'driver.log').start()
        try:
            wait_for(lambda: any(s.state == 'active' for s in ros_client.messages(state_topic)),
                     30, what=f'{driver_name} active')
            started = time.time()
            result = play(str(bag), '--with-commands')
            assert result.returncode == 2, result.stdout + result.stderr
            assert (f'replay_commands refused: {driver_name} subscribes to '
                    f'{namespace or ""}/capsubot/pwm') in result.stderr, result.stderr
            assert f'{driver_name} publishes {state_topic}' in result.stderr
            time.sleep(0.5)  # anything replayed would have reached the driver by now
            assert not [e for e in emulator.state()['output_events'] if e[0] >= started and e[1]]
            assert not emulator.state()['live']
            assert not any(s.output_enabled for s in ros_client.messages(state_topic)), \
                'a replayed supply state (output_enabled true) was mixed into the live topic'
        finally:
            driver.stop()


def test_replay_of_commands_stops_when_a_driver_appears(tmp_path, ros_client):
    """The graph is watched while the commands are replayed: a driver that starts meanwhile
    (here a renamed one, inactive) ends the replay, exit 1, before it is activated."""
    bag = write_bag(tmp_path / 'bag')
    player = NodeProcess([CAPSUBOT, 'play', str(bag), '--with-commands', '--loop'],
                         tmp_path / 'play.log').start()
    driver = None
    try:
        wait_for(lambda: 'replaying' in player.output(), 30, what='the replay to begin')
        driver = NodeProcess([DRIVER, *ros_args({'backend': 'sim'}, node_name='psu')],
                             tmp_path / 'driver.log').start()
        assert player.wait(timeout=30) == 1, player.output()
        # Stopped at once: the node's name may not be discovered yet.
        assert re.search(r'replay_commands: (/psu|a node not named yet) subscribes to '
                         r'/capsubot/pwm', player.output()), player.output()
        assert 'appeared during replay; replay stopped' in player.output()
    finally:
        player.stop()
        if driver is not None:
            driver.stop()
