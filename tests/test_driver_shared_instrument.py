"""Two drivers on channels 1 and 2 of one emulated N6700 (issue 13), each in its own namespace
with its own VISA session: each channel's list is loaded and triggered by commands naming it
alone (the emulator's per-channel log: no *TRG, every trigger of a channel came from a
TRIG:TRAN naming it), a change on one channel leaves the other's list running, and a
SIGKILLed driver's channel returns to 0 V within its instrument_watchdog_delay while the
other runs on (the global I/O watchdog does not trip: the live driver feeds it)."""
import signal
import time

import pytest

from support.instruments.supply_emulator import SupplyEmulator
from support.processes import wait_for
from support.ros.driver_session import Session, scpi_parameters, start_driver

DEADMAN_S = 1.0  # instrument_watchdog_delay: the list of a dead driver runs out within it
COMMANDS = {1: (0.06, 0.7, 12.0), 2: (0.1, 0.3, 5.0)}
LISTS = {1: ([12.0, 0.0], [0.042, 0.018]), 2: ([5.0, 0.0], [0.03, 0.07])}
CHANGED = (0.08, 0.5, 6.0)
CHANGED_LIST = ([6.0, 0.0], [0.04, 0.04])
LIST_COMMANDS = ('LIST:', 'INIT:TRAN', 'TRIG:TRAN', 'ABOR:TRAN', 'VOLT:MODE', 'OUTP ')


@pytest.fixture
def rig(tmp_path):
    emulator = SupplyEmulator(tmp_path, extra_args=('--channels', '2')).start()
    drivers, sessions = {}, {}
    try:
        for channel in (1, 2):
            drivers[channel] = start_driver(
                tmp_path, namespace=f'/ch{channel}', **scpi_parameters(
                    emulator, autostart=True, channel=channel, shared_instrument=True,
                    instrument_watchdog_delay=DEADMAN_S))
            sessions[channel] = Session(f'shared_client_{channel}', namespace=f'/ch{channel}')
        for channel, session in sessions.items():
            session.client.wait_for_subscribers(session.pwm, timeout=30)
            session.wait_state(lambda s: s.connected and s.state == 'active', f'driver {channel} active')
        yield emulator, drivers, sessions
    finally:
        for session in sessions.values():
            session.close()
        for driver in drivers.values():
            driver.stop()
        emulator.stop()


def _own_commands_only(state: dict, channel: int) -> None:
    """Every list command in the channel's log names this channel, none is a bare *TRG, and
    every trigger of the channel came from a TRIG:TRAN naming it."""
    log = [command for _, command in state['channel_log']]
    assert not [c for c in state['log'] if c.upper().startswith('*TRG')], state['log']
    list_commands = [c for c in log if c.upper().startswith(LIST_COMMANDS)]
    assert list_commands and all(f'(@{channel})' in c for c in list_commands), list_commands
    assert state['trigger_count'] == state['triggered_by_command'] > 0, state


def test_two_drivers_share_one_instrument_channel_by_channel(rig):
    emulator, drivers, sessions = rig
    for channel, session in sessions.items():
        session.feed(*COMMANDS[channel])
    for channel in (1, 2):
        wait_running_channel(emulator, channel, *LISTS[channel])
        _own_commands_only(emulator.state(channel), channel)
    assert emulator.state(1)['list_count'] != 'INF', 'a shared channel runs a finite list'

    # A change on channel 2 leaves channel 1's list running as it was.
    sessions[2].feed(*CHANGED)
    deadline = time.monotonic() + 10
    while True:
        first = emulator.state(1)
        assert first['list_volt'] == LISTS[1][0] and first['live'], first
        assert first['transient'] in ('running', 'initiated'), first  # initiated: its re-arm
        second = emulator.state(2)
        if second['running'] and second['list_volt'] == CHANGED_LIST[0]:
            break
        assert time.monotonic() < deadline, second
        time.sleep(0.05)
    for channel in (1, 2):
        _own_commands_only(emulator.state(channel), channel)

    # SIGKILL driver 1: its list runs out (0 V) within the dead-man time, channel 2 runs on.
    time.sleep(0.3)
    killed_at = time.time()
    drivers[1].stop(signal.SIGKILL)
    ran_out = wait_for(lambda: (lambda s: s if not s['running'] else None)(emulator.state(1)),
                       DEADMAN_S + 1.0, what='channel 1 list run out')
    assert ran_out['completed_count'] >= 1 and ran_out['output_voltage'] == 0.0, ran_out
    end_of_list = max(t for t, _ in ran_out['channel_log']) - killed_at
    print(f'channel 1 at 0 V {time.time() - killed_at:.2f} s after the kill '
          f'(last command {end_of_list:+.2f} s)')
    assert time.time() - killed_at <= DEADMAN_S + 0.5
    triggers = emulator.state(2)['trigger_count']
    for _ in range(10):  # 2 s: channel 2 keeps running its own list; no watchdog trip
        second = emulator.state(2)
        # 'initiated' for a moment in an off-time: its driver re-arms the finite list.
        assert second['transient'] in ('running', 'initiated') and second['live'], second
        assert second['list_volt'] == CHANGED_LIST[0], second
        assert emulator.state(1)['output_voltage'] == 0.0
        time.sleep(0.2)
    assert second['trigger_count'] > triggers, 'channel 2 is re-armed by its living driver'
    _own_commands_only(second, 2)
    assert second['wdog_tripped_at'] is None, 'the live driver keeps the global watchdog fed'
    assert drivers[2].returncode is None


def wait_running_channel(emulator, channel: int, volts, dwells) -> dict:
    def running():
        state = emulator.state(channel)
        if (state['running'] and state['live'] and state['list_volt'] == volts
                and state['list_dwel'] == pytest.approx(dwells)):
            return state
        return None
    return wait_for(running, 20, what=f'channel {channel} running {volts}')


def _driver_status(session, node: str, since: float):
    """The latest /diagnostics status of `node` received after `since` (monotonic), or None."""
    with session.client.lock:
        arrays = [m for t, m in session.client.received['/diagnostics'] if t >= since]
    found = [s for array in arrays for s in array.status if s.hardware_id == node]
    return found[-1] if found else None


def test_re_arms_on_a_lan_instrument_are_not_all_late_and_each_driver_names_its_status(rig):
    """On a LAN-attached N6700 every reply, the trigger's error check too, takes a few ms: a
    re-arm sent on its boundary is on time (issue 22: 45 of 45 were logged late). The
    drivers' /diagnostics statuses name their nodes, so the two stay apart."""
    emulator, drivers, sessions = rig
    sessions[2].feed(*COMMANDS[2])
    wait_running_channel(emulator, 2, *LISTS[2])
    emulator.write('EMUL:DELAY 0.002')  # 2 ms per reply, as over a LAN
    since = time.monotonic()
    first = wait_for(lambda: _driver_status(sessions[2], '/ch2/driver_node', since), 10,
                     what='a status of /ch2/driver_node')
    triggers = emulator.state(2)['trigger_count']
    time.sleep(3.0)  # about 6 re-arms (a finite list of 10 x 0.1 s, re-armed half-way)
    since = time.monotonic()
    last = wait_for(lambda: _driver_status(sessions[2], '/ch2/driver_node', since), 10,
                    what='a later status of /ch2/driver_node')
    re_arms = emulator.state(2)['trigger_count'] - triggers
    values = {kv.key: kv.value for kv in last.values}
    late = int(values['late_schedules']) - int({kv.key: kv.value for kv in first.values}['late_schedules'])
    print(f'{late} of {re_arms} re-arms late; the last trigger sent {values["trigger_lateness"]} '
          'after its boundary')
    assert re_arms >= 4, re_arms
    # All of them were late when the error check's round trip counted. A machine under load
    # wakes the driver late now and then (beside 2 busy loops 6 of 8 were): that is real
    # lateness, and reported as such.
    assert late < re_arms, (late, re_arms, values)
    assert last.name == '/ch2/driver_node: supply output', last
    other = wait_for(lambda: _driver_status(sessions[2], '/ch1/driver_node', 0.0), 10,
                     what='a status of /ch1/driver_node')
    assert other.name == '/ch1/driver_node: supply output' and other.name != last.name
    assert {kv.key: kv.value for kv in other.values}['resource'] == emulator.resource
