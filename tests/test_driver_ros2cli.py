"""driver_node and the other nodes under the real ROS 2 command-line tools: what a user
types must not loosen a limit, kill the node with an invalid transition, or start a node
when asking for --help. Skipped (saying why) without the tools; see support/ros/ros2cli.py."""
import signal
import subprocess
import time

import pytest

from support.processes import INSTALL
from support.ros.driver_session import TIMEOUT, Session, start_driver
from support.ros.ros2cli import ros2

pytestmark = pytest.mark.ros2cli

EXECUTABLES = [('capsubot_driver', 'driver_node'), ('capsubot_sim', 'sim_node'),
               ('capsubot_controller', 'controller_node'), ('capsubot_bag', 'recorder'),
               ('capsubot_bag', 'player')]
# No daemon left behind; time to discover the node (2 s missed it once on a busy machine).
DISCOVERY = ('--no-daemon', '--spin-time', '5')


@pytest.mark.parametrize('package, executable', EXECUTABLES)
def test_help_prints_usage_and_starts_no_node(tmp_path, package, executable):
    result = subprocess.run([str(INSTALL / package / 'lib' / package / executable), '--help'],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f'usage: {executable}'), result.stdout[:300]
    assert 'parameters (name (default)' in result.stdout
    assert list(tmp_path.iterdir()) == []  # the recorder did not start a bag


def test_ros2_run_recorder_help_does_not_record(tmp_path):
    result = ros2('run', 'capsubot_bag', 'recorder', '--help', cwd=tmp_path, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith('usage: recorder') and list(tmp_path.iterdir()) == []


def test_ros2_param_lifecycle_and_service_tools_against_the_driver(tmp_path):
    driver = start_driver(tmp_path, backend='sim', autostart=True)
    session = Session('ros2cli_test_client')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active')
        # Loosening a limit at run time is refused with the reason (tightening: test_driver_node_sim).
        result = ros2('param', 'set', *DISCOVERY, '/driver_node', 'max_voltage', '100.0')
        assert 'Setting parameter failed' in result.stdout + result.stderr
        assert 'limits can only be tightened at run time' in result.stdout + result.stderr
        # Invalid transitions: ros2 lifecycle refuses them itself; a raw service call
        # reaches the node, which refuses it and lives on.
        result = ros2('lifecycle', 'set', *DISCOVERY, '/driver_node', 'activate')
        assert result.returncode != 0 and 'Unknown transition' in result.stderr, result.stderr
        result = ros2('service', 'call', '/driver_node/change_state',
                      'lifecycle_msgs/srv/ChangeState', '{transition: {id: 3}}')
        assert 'success=False' in result.stdout, result.stdout + result.stderr
        assert driver.returncode is None and session.lifecycle_state() == 'active'
        # shutdown: finalized, and the process stays (as a managed node does).
        result = ros2('lifecycle', 'set', *DISCOVERY, '/driver_node', 'shutdown')
        assert result.returncode == 0, result.stdout + result.stderr
        time.sleep(1.0)
        assert driver.returncode is None and session.lifecycle_state() == 'finalized'
        session.wait_schedule(lambda s: s.reason == 'shutdown', 'output off at shutdown')
        assert driver.stop(signal.SIGINT) == 0
        assert 'Traceback' not in driver.output()
    finally:
        session.close()
        driver.stop()
