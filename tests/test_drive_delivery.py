"""`capsubot drive` exits only after its last message reached every subscriber."""
from __future__ import annotations

from support.bags.reading import read_bag
from support.processes import NodeProcess, executable

CAPSUBOT = str(executable('capsubot_bringup', 'capsubot'))


def test_the_final_stop_of_drive_is_in_the_recording(tmp_path):
    bag = tmp_path / 'bag'
    with NodeProcess([CAPSUBOT, 'record', '-o', str(bag), '--topics', '/cmd_vel'],
                     tmp_path / 'record.log') as record:
        drive = NodeProcess([CAPSUBOT, 'drive', '--profile', '+0.01:1,-0.01:1', '--rate', '20',
                             '--wait-for', 'recorder'], tmp_path / 'drive.log').start()
        assert drive.wait(timeout=60) == 0, drive.output()
        # The recorder is stopped the moment drive has exited: the final 0 m/s
        # must already have been delivered, not still be on its way.
        assert record.stop() == 0, record.output()
    commands = [float(twist.linear.x) for _, twist in read_bag(bag)['/cmd_vel']]
    assert commands[0] == 0.01 and commands[-1] == 0.0
    assert -0.01 in commands
    assert commands.count(0.0) == 1, 'the final stop is sent once, after the profile'
    assert 'not acknowledged' not in drive.output()
