"""launch_testing test of a capsubot launch file: the driver is activated once, a
deactivate sticks, an operator's cleanup and configure leave it inactive (the launch file
activates after its own first configure only), and every node exits cleanly at shutdown.

    launch_test tests/launch/deactivate_sticks_launch_test.py launch_file:=sim.launch.py
    launch_test tests/launch/deactivate_sticks_launch_test.py launch_file:=supply.launch.py \
        resource:=TCPIP::127.0.0.1::5025::SOCKET

Run by tests/test_launch_files.py (with the supply emulator for supply.launch.py), with tests/ on
PYTHONPATH for the test helpers (support/).
"""
import pathlib
import time
import unittest

import launch
import launch_testing.actions
import launch_testing.asserts
from geometry_msgs.msg import Twist
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription, OpaqueFunction
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from lifecycle_msgs.msg import Transition
from rclpy.qos import qos_profile_sensor_data

from capsubot_msgs.msg import CapsuleState
from support.ros.driver_session import Session  # tests/ on PYTHONPATH: test_launch_files.py

LAUNCH_DIR = pathlib.Path(__file__).resolve().parents[2] / 'install' / 'capsubot_bringup' / \
    'share' / 'capsubot_bringup' / 'launch'
ACTIVE_TIMEOUT = 90.0


def _include(context):
    name = LaunchConfiguration('launch_file').perform(context)
    resource = LaunchConfiguration('resource').perform(context)
    arguments = {'resource': resource} if name == 'supply.launch.py' else {}
    return [IncludeLaunchDescription(PythonLaunchDescriptionSource(str(LAUNCH_DIR / name)),
                                     launch_arguments=arguments.items())]


def generate_test_description():
    return launch.LaunchDescription([
        DeclareLaunchArgument('launch_file', description='sim.launch.py or supply.launch.py'),
        DeclareLaunchArgument('resource', default_value='', description='supply.launch.py: VISA'),
        OpaqueFunction(function=_include),
        launch_testing.actions.ReadyToTest(),
    ])


class TestDeactivateSticks(unittest.TestCase):
    """While the suite runs."""

    def test_activated_once_and_deactivate_sticks(self):
        session = Session('launch_testing_client')
        try:
            session.client.wait_for_subscribers(session.pwm, timeout=ACTIVE_TIMEOUT)
            # Every node up (the controller may take long to load its map), so that the
            # shutdown after this test finds none of them still starting.
            cmd_vel = session.client.publisher(Twist, '/cmd_vel', 10)
            session.client.wait_for_subscribers(cmd_vel, timeout=ACTIVE_TIMEOUT)
            session.wait_state(lambda s: s.state == 'active' and s.connected,
                               'driver activated by the launch file', timeout=ACTIVE_TIMEOUT)
            session.feed(0.06, 0.7, 12.0)
            if session.states()[-1].backend == 'sim':
                # The simulator loads its compiled kernels at first use (seconds, signals wait
                # meanwhile): go on once it has simulated the solenoid pulling.
                session.client.collect(CapsuleState, '/capsubot/state', qos_profile_sensor_data)
                session.wait_driving(
                    lambda: any(m.force for m in session.client.messages('/capsubot/state')),
                    'the simulator stepping with the output on', ACTIVE_TIMEOUT)
            session.wait_driving(lambda: session.schedules()[-1].output_enabled, 'the output on')
            self.assertTrue(session.transition(Transition.TRANSITION_DEACTIVATE))
            time.sleep(2.0)  # the old handler re-activated within 30 ms; commands keep coming
            self.assertEqual(session.lifecycle_state(), 'inactive')
            latest = session.schedules()[-1]
            self.assertFalse(latest.output_enabled, latest)
            self.assertFalse(any(s.state == 'active' for s in session.states()[-5:]))
            # An operator's cleanup then configure: configuring -> inactive once more, which
            # the old handler (on every such change) followed with activate 2-5 ms later.
            self.assertTrue(session.transition(Transition.TRANSITION_CLEANUP))
            self.assertEqual(session.lifecycle_state(), 'unconfigured')
            configured = len(session.states())
            self.assertTrue(session.transition(Transition.TRANSITION_CONFIGURE))
            time.sleep(2.0)  # commands keep coming meanwhile
            self.assertEqual(session.lifecycle_state(), 'inactive')
            self.assertFalse(session.schedules()[-1].output_enabled)
            self.assertFalse(any(s.state == 'active' for s in session.states()[configured:]))
        finally:
            session.close()


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    """After launch stopped every node (SIGINT)."""

    def test_every_node_exited_cleanly(self, proc_info):
        launch_testing.asserts.assertExitCodes(proc_info)
