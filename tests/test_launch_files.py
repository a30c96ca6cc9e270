"""The launch files with the real ROS 2 tools: launch_testing (`launch_test`, with
tests/launch/deactivate_sticks_launch_test.py) and `ros2 launch` as a terminal runs it,
in a process group of its own.

- deactivate sticks: the driver is activated once after configure, never again, also not
  after an operator's cleanup and configure (with the supply: its output went on once, for
  the drive before the deactivate, never after);
- Ctrl-C (SIGINT to the whole group, as a terminal sends it, then launch's own SIGINT;
  and SIGTERM after SIGINT) leaves the output off, the bag whole, every node exit 0
  with no traceback (the sim file in a namespace, `namespace:=/rail1`: the nodes, the
  driver's activation and the recording follow it);
- missing and bad arguments are refused before any node starts;
- `ros2 launch -p` shows the nodes, and each file declares only its own arguments.

The tools come from ../shared/ros2cli (installed once per venv, see support/ros/ros2cli.py)
or a system ROS 2 Jazzy; without either these tests are skipped, saying why. (launch_pytest
is installed too, but its plugin does not work with this project's pytest 9.)
"""
import os
import pathlib
import re
import signal
import subprocess
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import qos_profile_sensor_data

from capsubot_msgs.msg import CapsuleState
from support.bags.reading import read_bag
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import ROOT, alive, wait_for
from support.ros.driver_session import Session
from support.ros.ros2cli import ros2, ros2_environment

pytestmark = [pytest.mark.e2e, pytest.mark.ros2cli]
LAUNCH_TEST = ROOT / 'tests' / 'launch' / 'deactivate_sticks_launch_test.py'
ACTIVE_TIMEOUT = 90.0
NODES = ('recorder', 'sim_node', 'driver_node', 'controller_node')


@pytest.fixture(scope='module')
def emulator(tmp_path_factory):
    with SupplyEmulator(tmp_path_factory.mktemp('launch_emulator')) as instance:
        yield instance


# -- launch_testing: deactivate sticks ---------------------------------------------

@pytest.mark.parametrize('launch_file', ['sim.launch.py', 'supply.launch.py'])
def test_launch_activates_the_driver_once_and_deactivate_sticks(launch_file, emulator):
    emulator.reset()
    started = time.time()
    arguments = [f'launch_file:={launch_file}']
    if launch_file == 'supply.launch.py':
        arguments.append(f'resource:={emulator.resource}')
    environment = ros2_environment()
    helpers = os.pathsep.join(filter(None, (str(ROOT / 'tests'), environment.get('PYTHONPATH'))))  # support/
    result = subprocess.run(['launch_test', str(LAUNCH_TEST), *arguments], env={**environment, 'PYTHONPATH': helpers},
                            capture_output=True, text=True, timeout=300)
    text = result.stdout + result.stderr
    assert result.returncode == 0, text[-4000:]
    assert 'test_activated_once_and_deactivate_sticks' in text and 'FAILED' not in text
    if launch_file == 'supply.launch.py':
        assert not emulator.state()['live']
        events = [e for e in emulator.state()['output_events'] if e[0] >= started]
        assert [on for _, on, _ in events] == [True, False], events  # the drive, then off


# -- ros2 launch as from a terminal ------------------------------------------------

class Launch:
    """`ros2 launch capsubot_bringup FILE ARGS` in a process group of its own."""

    def __init__(self, log: pathlib.Path, name: str, *arguments: str):
        self.log = log
        self.process = subprocess.Popen(
            ['ros2', 'launch', 'capsubot_bringup', name, *arguments], env=ros2_environment(),
            stdout=open(log, 'wb'), stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        return self.log.read_text(errors='replace')

    def signal_group(self, signum: int) -> None:
        os.killpg(self.process.pid, signum)

    def wait(self, timeout: float) -> int:
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.signal_group(signal.SIGKILL)
            raise

    def kill(self) -> None:
        if self.process.poll() is None:
            self.signal_group(signal.SIGKILL)
            self.process.wait(timeout=10)


def check_clean_exit(launch: Launch, nodes) -> None:
    """Every node finished with exit code 0 and no traceback (a node slower than launch's
    5 s may get launch's SIGTERM, which it handles the same way; never SIGKILL)."""
    text = launch.output()
    assert 'Traceback' not in text, text[-4000:]
    assert 'process has died' not in text and "'SIGKILL'" not in text, text[-4000:]
    for node in nodes:
        assert f'[INFO] [{node}-' in text and 'process has finished cleanly' in text, node
    assert text.count('process has finished cleanly') == len(nodes), text[-3000:]


def recorder_received(session: Session, topic: str) -> int:
    """How many messages of `topic` the recorder has reported (on /diagnostics) receiving."""
    received = 0
    for array in session.client.messages('/diagnostics'):
        for status in array.status:
            if status.name == 'capsubot_bag: recorder':
                received = max([received] + [int(kv.value) for kv in status.values
                                             if kv.key == f'{topic} received'])
    return received


def test_ctrl_c_twice_to_the_sim_launch_group_leaves_output_off_and_the_bag_whole(tmp_path):
    bag = tmp_path / 'bag'
    launch = Launch(tmp_path / 'launch.log', 'sim.launch.py', f'record:={bag}', 'namespace:=/rail1')
    session = Session('launch_ctrl_c_client', namespace='/rail1')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=ACTIVE_TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active', timeout=ACTIVE_TIMEOUT)
        session.feed(0.06, 0.7, 12.0)
        wait_for(lambda: 'policy nearest' in launch.output(), ACTIVE_TIMEOUT, what='controller')
        # The simulator loads its compiled kernels at their first use (seconds, signals
        # wait meanwhile): Ctrl-C once it has simulated the solenoid pulling.
        session.client.collect(CapsuleState, '/rail1/capsubot/state', qos_profile_sensor_data)
        session.client.collect(DiagnosticArray, '/diagnostics')
        session.wait_driving(lambda: any(m.force for m in session.client.messages('/rail1/capsubot/state')),
                             'the simulator stepping with the output on', ACTIVE_TIMEOUT)
        session.wait_driving(lambda: session.schedules()[-1].output_enabled, 'the output on')
        # ros2 launch starts every node at once and nothing waits for the recorder to match
        # the others' publishers (capsubot up does): Ctrl-C once it has recorded some.
        session.wait_driving(lambda: recorder_received(session, '/rail1/capsubot/state') > 0
                             and recorder_received(session, '/rail1/capsubot/schedule') > 0,
                             'the recorder receiving state and schedules', ACTIVE_TIMEOUT)
        launch.signal_group(signal.SIGINT)  # Ctrl-C in the terminal: every process of the group
        time.sleep(0.3)
        launch.signal_group(signal.SIGINT)  # ... and again
        assert launch.wait(timeout=60) == 0, launch.output()[-3000:]
        wait_for(lambda: session.schedules()[-1].reason == 'shutdown', 10, what='output off')
        assert not session.schedules()[-1].output_enabled
    finally:
        session.close()
        launch.kill()
    check_clean_exit(launch, NODES)
    # Whole: closed with its summary and metadata.yaml (every reader opens it). Every node
    # stops at once here, so unlike with `capsubot up` the recorder may close before the
    # driver's final off schedule arrives.
    messages = read_bag(bag)
    assert (bag / 'metadata.yaml').exists() and messages['/rail1/capsubot/schedule']
    assert all(t.startswith('/rail1/') or t in ('/diagnostics', '/rosout', '/parameter_events')
               for t in messages), sorted(messages)


def test_sigint_then_sigterm_to_the_supply_launch_group_ends_every_node_output_off(tmp_path, emulator):
    emulator.reset()
    launch = Launch(tmp_path / 'launch.log', 'supply.launch.py', f'resource:={emulator.resource}')
    session = Session('launch_sigterm_client')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=ACTIVE_TIMEOUT)
        session.wait_state(lambda s: s.state == 'active' and s.connected, 'driver active',
                           timeout=ACTIVE_TIMEOUT)
        session.feed(0.06, 0.7, 12.0)
        wait_for(lambda: 'policy nearest' in launch.output(), ACTIVE_TIMEOUT, what='controller')
        session.wait_driving(lambda: emulator.state()['live'], 'the output on')
        pids = [int(pid) for pid in re.findall(r'process started with pid \[(\d+)\]',
                                                  launch.output())]
        launch.signal_group(signal.SIGINT)
        time.sleep(0.2)
        # SIGTERM makes ros2 launch itself quit at once ("can result in orphaned processes");
        # the nodes got it too and must end by themselves, output off.
        launch.signal_group(signal.SIGTERM)
        wait_for(lambda: not any(alive(pid) for pid in pids), 30, what='every node to end')
    finally:
        session.close()
        launch.kill()
    assert 'Traceback' not in launch.output(), launch.output()[-3000:]
    state = emulator.state()
    assert not state['live'] and state['protection'] == '', state
    assert not state['wdog_enabled'], state['log'][-8:]  # a clean shutdown disarms the watchdog


@pytest.mark.parametrize('name, arguments, message', [
    ('supply.launch.py', [], "required argument 'resource'"),
    ('sim.launch.py', ['params:=/nonexistent/params.yaml'], 'does not exist'),
    ('sim.launch.py', ['params:={typo}'], 'section "driver" of'),
    ('sim.launch.py', ['real_time_factor:=3'], 'real_time_factor: only simulated time'),
    ('sim.launch.py', ['closed_loop:=maybe'], 'closed_loop must be true or false'),
    ('sim.launch.py', ['namespace:=/1rail'], 'not a valid ROS namespace'),
    ('sim.launch.py', ['tracker_params:={typo}'], 'add the simulated camera (--camera-sim)'),
    ('supply.launch.py', ['resource:=TCPIP::x::5025::SOCKET', 'tracker_params:={typo}'],
     'no section for node /tracker_node'),
    ('supply.launch.py', ['resource:=TCPIP::x::5025::SOCKET', 'map:='], ''),
])
def test_missing_and_bad_arguments_are_refused_before_any_node_starts(
        tmp_path, name, arguments, message):
    if not message:  # the last case only checks that supply.launch.py has no sim_time
        result = ros2('launch', 'capsubot_bringup', name, '--show-args')
        assert 'sim_time' not in result.stdout and 'resource' in result.stdout
        result = ros2('launch', 'capsubot_bringup', 'sim.launch.py', '--show-args')
        assert "'resource'" not in result.stdout and "'sim_time'" in result.stdout
        return
    typo = tmp_path / 'typo.yaml'
    typo.write_text('driver:\n  ros__parameters:\n    max_voltage: 5.0\n')
    arguments = [a.format(typo=typo) for a in arguments]
    result = ros2('launch', 'capsubot_bringup', name, *arguments, timeout=60)
    text = result.stdout + result.stderr
    assert result.returncode != 0, text[-2000:]
    assert message in text, text[-2000:]
    assert 'process started' not in text


def test_print_description_shows_the_nodes():
    for name, executables in (('sim.launch.py', ('recorder', 'sim_node', 'driver_node',
                                                 'controller_node', 'tracker_node', 'camera_sim_node')),
                              ('supply.launch.py', ('driver_node', 'controller_node', 'tracker_node'))):
        result = ros2('launch', '-p', 'capsubot_bringup', name,
                      *(['resource:=TCPIP::x::5025::SOCKET'] if 'supply' in name else []))
        assert result.returncode == 0, result.stderr
        for executable in executables:
            assert f"exec='{executable}'" in result.stdout, (name, result.stdout)
        assert 'OpaqueFunction' not in result.stdout
