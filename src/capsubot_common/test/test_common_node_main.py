"""run_node and the guarded lifecycle node, in processes of their own and in this one."""
import os
import signal
import subprocess
import sys

import pytest

PROBE = r'''
import os, signal, sys, time
from rclpy.node import Node
from capsubot_common.node_main import run_node
from capsubot_common.parameters import DOUBLE, ParameterSpec, ParameterTable
from capsubot_common.ros_parameters import declare_parameters

TABLE = ParameterTable('probe', 'capsubot_common', (
    ParameterSpec('period', DOUBLE, 0.1, 's', 'how often', range=(0.01, 1.0)),))


class Probe(Node):
    def __init__(self, argv):
        super().__init__('probe')
        declare_parameters(self, TABLE, argv=argv)


def spin(node, executor, stop):
    print('spinning', flush=True)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.05)
    return 0


def finish(node, code):
    print('finishing', flush=True)
    os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C during the orderly shutdown
    time.sleep(0.2)
    print('finished', flush=True)
    return 3


sys.exit(run_node('probe', lambda start: Probe(start.argv), summary='Probes the contract.',
                  parameters=TABLE, spin=spin, finish=finish))
'''


def probe(*args, **kwargs):
    return subprocess.Popen([sys.executable, '-c', PROBE, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def test_help_comes_from_the_table_without_starting_ros():
    process = probe('--help')
    out, err = process.communicate(timeout=60)
    assert process.returncode == 0, err
    assert out.startswith('usage: probe') and '  period (0.1): double [s], 0.01 .. 1\n' in out
    assert 'spinning' not in out


def test_refused_parameters_end_the_process_with_one_line_and_exit_code_2():
    process = probe('--ros-args', '-p', 'period:=5.0')
    out, err = process.communicate(timeout=60)
    assert process.returncode == 2
    assert err.strip().splitlines() == [
        'probe: parameter period = 5.0: must be a double in 0.01 .. 1 s (from -p period:=5.0); '
        'nothing was started']
    assert 'spinning' not in out


def test_ros_arguments_rcl_refuses_end_the_process_with_exit_code_2():
    process = probe('--ros-args', '-p', 'period:=')
    out, err = process.communicate(timeout=60)
    assert process.returncode == 2
    assert "probe: failed to initialize rcl: Couldn't parse parameter override rule" in err
    assert 'Traceback' not in err and 'spinning' not in out


def test_a_burst_of_stop_signals_runs_the_orderly_shutdown_once_and_its_exit_code():
    process = probe()
    try:
        assert process.stdout.readline().strip() == 'spinning'
        for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT) * 20:
            os.kill(process.pid, signum)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 3, err
    assert out.split() == ['finishing', 'finished'] and 'Traceback' not in err


@pytest.fixture
def ros_context():
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def test_an_invalid_transition_is_refused_and_a_valid_one_runs(ros_context):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    from capsubot_common.lifecycle import GuardedLifecycleNode
    node = GuardedLifecycleNode('guarded', context=ros_context)
    try:
        services = {service.srv_name: service for service in node.services}
        change_state = services['/guarded/change_state'].callback

        def ask(transition_id=0, label=''):
            request = ChangeState.Request(transition=Transition(id=transition_id, label=label))
            return change_state(request, ChangeState.Response()).success

        assert node.lifecycle_state() == 'unconfigured'
        assert not ask(Transition.TRANSITION_ACTIVATE)  # rclpy alone raises RCLError here
        assert not ask(99) and not ask(label='deactivate')
        assert ask(label='configure') and node.lifecycle_state() == 'inactive'
        assert ask(Transition.TRANSITION_ACTIVATE) and node.lifecycle_state() == 'active'
        assert node.valid_transitions() == {Transition.TRANSITION_DEACTIVATE: 'deactivate',
                                            Transition.TRANSITION_ACTIVE_SHUTDOWN: 'shutdown'}
        assert ask(label='shutdown') and node.lifecycle_state() == 'finalized'
        assert not ask(Transition.TRANSITION_CONFIGURE) and node.valid_transitions() == {}
    finally:
        node.destroy_node()
