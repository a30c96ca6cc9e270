"""`capsubot up` says so, in its log and on /diagnostics, when the suite cannot keep up."""
import signal

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e

KEEP_UP = 'capsubot_up: keeping up with the clock'


def test_a_real_time_factor_the_machine_cannot_follow_is_reported(tmp_path, ros_client):
    ros_client.collect(DiagnosticArray, '/diagnostics')
    up = NodeProcess(['capsubot', 'up', '--sim-time', '--real-time-factor', '1000'],
                     tmp_path / 'up.log')
    with up:
        wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 120,
                 what='capsubot up ready')
        assert up.returncode is None, up.output()
        wait_for(lambda: 'cannot keep up: the simulator runs at' in up.output(), 30,
                 what='the keep-up warning in the log')

        def verdicts():
            return [status for array in ros_client.messages('/diagnostics')
                    for status in array.status if status.name == KEEP_UP]
        warned = wait_for(lambda: [s for s in verdicts() if s.level == DiagnosticStatus.WARN], 30,
                          what='the keep-up warning on /diagnostics')
        assert 'instead of the requested 1000x' in warned[-1].message
        assert any(kv.key == 'simulator_rate' for kv in warned[-1].values)
        assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]
    assert 'the suite did not keep up with its clock' in up.output()
