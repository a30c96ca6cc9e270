"""End to end: `capsubot up` in lockstep simulated time (`--real-time-factor max`), a
/cmd_vel profile from another process, SIGINT, then checks made on the recorded bag alone
(issue 7). The simulator waits for `capsubot drive` from the start (`--lockstep-wait-for`), so
the run does not depend on how busy the machine is."""
import os
import re
import signal

import pytest

from capsubot_bringup.plan import LOCKSTEP_DRIVER_COMMAND_TIMEOUT
from support.bags.reading import commanded_stretches, housing_velocity, read_bag
from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e

SPEED = 0.012        # m/s, well inside the default map's reach in both directions
STRETCH = 6.0        # s of simulated time per stretch
SETTLE = 2.0         # s excluded at the start of each stretch


def capsubot(*args) -> list[str]:
    return ['capsubot', *args]


@pytest.fixture
def suite(tmp_path):
    bag = tmp_path / 'bag'
    up = NodeProcess(capsubot('up', '--sim-time', '--real-time-factor', 'max',
                              '--lockstep-wait-for', 'capsubot_drive', '--record', str(bag)),
                     tmp_path / 'up.log')
    with up:
        wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 120,
                 what='capsubot up ready')
        assert up.returncode is None, up.output()
        yield up, bag, tmp_path


def test_profile_is_followed_and_output_is_off_at_the_end(suite):
    up, bag, tmp_path = suite
    profile = f'+{SPEED}:{STRETCH},0:3,-{SPEED}:{STRETCH}'
    drive = NodeProcess(capsubot('drive', '--sim-time', '--profile', profile,
                                 '--wait-for', 'controller_node', '--wait-for', 'recorder'),
                        tmp_path / 'drive.log')
    with drive:
        assert drive.wait(timeout=120) == 0, drive.output()
    assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]

    messages = read_bag(bag)
    stretches = [s for s in commanded_stretches(messages) if s[1] - s[0] > STRETCH / 2]
    moving = [s for s in stretches if s[2] != 0.0]
    assert [s[2] for s in moving] == [SPEED, -SPEED], stretches
    achieved = []
    for start, end, velocity in moving:
        measured = housing_velocity(messages, start + SETTLE, end)
        achieved.append(measured)
        print(f'commanded {velocity:+.4f} m/s, achieved {measured:+.5f} m/s '
              f'({100 * (measured - velocity) / velocity:+.2f} %)')
        assert measured == pytest.approx(velocity, rel=0.05)
    assert achieved[0] > 0 > achieved[1], 'direction did not reverse'

    final_supply = messages['/capsubot/supply_state'][-1][1]
    assert not final_supply.output_enabled, final_supply
    final_schedule = messages['/capsubot/schedule'][-1][1]
    assert (not final_schedule.output_enabled) or max(final_schedule.voltages, default=0) == 0
    final_state = messages['/capsubot/state'][-1][1]
    assert final_state.force == 0.0


def test_killing_the_controller_stops_the_output_and_is_reported(suite, ros_client):
    from capsubot_msgs.msg import PwmCommand
    up, bag, tmp_path = suite
    ros_client.collect(PwmCommand, '/capsubot/pwm')
    drive = NodeProcess(capsubot('drive', '--sim-time', '--profile', f'+{SPEED}:60'),
                        tmp_path / 'drive.log').start()
    try:
        match = wait_for(lambda: re.search(r'controller_node is up \(pid (\d+)\)', up.output()),
                         10, what='controller pid')
        wait_for(lambda: len([m for m in ros_client.messages('/capsubot/pwm')
                              if m.amplitude > 0]) > 5, 60, what='the controller driving')
        os.kill(int(match.group(1)), signal.SIGKILL)
        wait_for(lambda: up.returncode is not None, 60, what='capsubot up to stop')
    finally:
        drive.stop()
    assert up.returncode == 1
    assert re.search(r'node controller_node died', up.output()), up.output()[-2000:]

    messages = read_bag(bag)
    last_command = messages['/capsubot/pwm'][-1][0] * 1e-9
    off = [(t * 1e-9, s) for t, s in messages['/capsubot/schedule']
           if t * 1e-9 >= last_command and not s.output_enabled]
    recorded = [(round(t * 1e-9, 3), s.sequence, s.reason, s.output_enabled)
                for t, s in messages['/capsubot/schedule']]
    assert off, (f'no output-off schedule after the last command at {last_command:.3f} s; schedules '
                 f'(log time s, number, reason, enabled): {recorded}\n{up.output()[-4000:]}')
    # The clock waits for the controller that died (it is a lockstep participant), so the
    # output goes off within the driver's watchdog of simulated time, as `capsubot up` stops.
    assert off[0][0] - last_command <= LOCKSTEP_DRIVER_COMMAND_TIMEOUT + 0.1
    assert not messages['/capsubot/supply_state'][-1][1].output_enabled


def test_scpi_backend_runs_lists_on_the_emulator_and_ctrl_c_leaves_output_off(tmp_path):
    from support.instruments.supply_emulator import SupplyEmulator
    with SupplyEmulator(tmp_path) as emulator:
        up = NodeProcess(capsubot('up', '--backend', 'scpi', '--resource', emulator.resource),
                         tmp_path / 'up.log')
        with up:
            wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 120,
                     what='capsubot up ready')
            assert up.returncode is None, up.output()
            drive = NodeProcess(capsubot('drive', '--profile', f'+{SPEED}:60'),
                                tmp_path / 'drive.log').start()
            try:
                def list_running():
                    state = emulator.state()
                    return state if state['running'] and state['output'] else None
                state = wait_for(list_running, 30, what='a list running on the emulator')
                volts, dwells = state['list_volt'], state['list_dwel']
                assert len(volts) == 2 and volts[1] == 0.0 and volts[0] > 0
                on, off = dwells
                assert on > 0 and off > 0
                period_ms, on_ms = round((on + off) * 1e3, 6), round(on * 1e3, 6)
                assert period_ms == int(period_ms) and on_ms == int(on_ms), dwells
            finally:
                drive.stop()
            assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]
        final = emulator.state()
        assert final['output'] is False, final


def test_a_node_refusing_its_parameters_stops_the_suite_with_a_report(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('driver_node:\n  ros__parameters:\n    max_voltage: -5.0\n')
    up = NodeProcess(capsubot('up', '--params', str(params)), tmp_path / 'up.log')
    with up:
        wait_for(lambda: up.returncode is not None, 120, what='capsubot up to give up')
    assert up.returncode == 1
    text = up.output()
    assert 'max_voltage' in text
    assert re.search(r'node driver_node died \(exit code 2\)', text), text[-2000:]
    assert 'suite ready' not in text
