"""`capsubot drive --sim-time` once its suite is gone (issue 22: it waited for ever, silently):
the clock owner exits (its /clock publisher leaves the graph), dies (no /clock for
CLOCK_SILENCE_S of wall time), or every /cmd_vel subscriber leaves; drive says which and
exits 1 within a few wall seconds."""
from __future__ import annotations

import signal
import time

import pytest
from geometry_msgs.msg import Twist

from capsubot_common.clock_watch import CLOCK_SILENCE_S
from support.processes import NodeProcess, executable, wait_for
from support.ros.client import TestClient

CAPSUBOT = str(executable('capsubot_bringup', 'capsubot'))
EXIT_WITHIN = CLOCK_SILENCE_S + 7.0  # s of wall time: the silence, the last 0 m/s, the exit


@pytest.mark.parametrize('loss, said', [
    ('owner exits', '/clock has no publisher any more'),
    ('owner killed', 'no /clock message for'),
    ('subscribers leave', '/cmd_vel has no subscriber any more'),
])
def test_drive_on_sim_time_exits_when_its_suite_is_gone(tmp_path, loss, said):
    sim = NodeProcess.node('capsubot_sim', 'sim_node', tmp_path,
                           parameters={'publish_clock': True}).start()
    commander = TestClient('drive_clock_test')  # the subscriber drive waits for (by name)
    commander.collect(Twist, '/cmd_vel')
    drive = NodeProcess([CAPSUBOT, 'drive', '--sim-time', '--profile', '+0.01:3600',
                         '--rate', '20', '--wait-for', 'drive_clock_test'],
                        tmp_path / 'drive.log').start()
    try:
        wait_for(lambda: len(commander.messages('/cmd_vel')) >= 5, 60, what='drive driving')
        lost = time.monotonic()
        if loss == 'subscribers leave':
            commander.close()
        else:
            sim.stop(signal.SIGINT if loss == 'owner exits' else signal.SIGKILL)
        code = drive.wait(timeout=EXIT_WITHIN + 20)
        took = time.monotonic() - lost
        output = drive.output()
        print(f'{loss}: drive exited {code} {took:.1f} s after')
        assert code == 1, output
        assert said in output and 'stopping' in output, output
        assert took <= EXIT_WITHIN, (took, output)
    finally:
        drive.stop()
        sim.stop()
        if loss != 'subscribers leave':
            commander.close()
