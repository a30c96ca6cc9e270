"""Fault injection: driver_node (scpi backend) against the supply emulator while a command
stream keeps coming, as from the controller. For every fault the emulator's own record of
its output (output_events, wall-clock times) must show the output off within 1 s of the
fault, and never on again after it, also once the link has returned: the driver latched
the output off and waits to be activated again.

One emulator and one driver serve the link faults in turn (the driver is re-armed
between them, as an operator would); the driver-death case has its own.
"""
import signal
import time

import pytest
from lifecycle_msgs.msg import Transition

from support.instruments.supply_emulator import SupplyEmulator
from support.processes import wait_for
from support.ros.driver_session import TIMEOUT, Session, scpi_parameters, start_driver, wait_running

OFF_WITHIN = 1.0      # s after the fault: the acceptance criterion
FAULT_S = 2.0         # s the link stays broken before it returns by itself
AFTER_S = 1.0         # s the commands keep coming once the driver has reconnected
COMMAND = (0.06, 0.7, 12.0)
LIST = ([12.0, 0.0], [0.042, 0.018])


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp('faults')
    emulator = SupplyEmulator(log_dir).start()
    driver = start_driver(log_dir, **scpi_parameters(emulator, autostart=True))
    session = Session('fault_test_client')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.connected and s.state == 'active', 'driver active')
        session.feed(*COMMAND)
        yield emulator, driver, session
    finally:
        session.close()
        driver.stop()
        emulator.stop()


def arm(emulator, driver, session) -> None:
    """Link healthy, driver active, the commanded list running on the emulator."""
    assert driver.returncode is None, driver.output()[-2000:]
    emulator.write('EMUL:FAULT NONE;EMUL:ERROR NONE')
    session.feed(*COMMAND)
    session.wait_state(lambda s: s.connected, 'driver connected')
    if session.lifecycle_state() != 'active':
        assert session.transition(Transition.TRANSITION_ACTIVATE)
    wait_running(emulator, *LIST, 'the list running before the fault')


def events_after(state: dict, t0: float) -> list:
    return [event for event in state['output_events'] if event[0] >= t0]


def check_off_and_latched(emulator, session, t0: float, what: str) -> None:
    """Output off within OFF_WITHIN of t0, then never on again; the driver latched."""
    events = events_after(emulator.state(), t0)
    assert events and events[0][1] is False, (what, events)
    print(f'{what}: output off {events[0][0] - t0:.3f} s after the fault ({events[0][2]})')
    assert events[0][0] - t0 <= OFF_WITHIN, (what, events[0][0] - t0, events)
    assert not any(on for _, on, _ in events), (what, events)
    state = session.wait_state(lambda s: s.state == 'fault', f'{what}: latched')
    assert state.stop_reason.startswith('latched:') and not state.running, state
    assert session.lifecycle_state() == 'inactive'


@pytest.mark.parametrize('mode', ['DROP', 'REFUSE', 'HANG', 'MUTE', 'GARBAGE', 'SLOW'])
def test_link_fault_turns_the_output_off_and_it_stays_off_after_the_link_returns(rig, mode):
    emulator, driver, session = rig
    arm(emulator, driver, session)
    t0 = emulator.fault(mode, FAULT_S)
    session.wait_state(lambda s: not s.connected, f'{mode}: fault seen by the driver')
    wait_for(lambda: emulator.state()['fault_mode'] == 'NONE', FAULT_S + 5, what='link back')
    session.wait_state(lambda s: s.connected, f'{mode}: reconnected', timeout=TIMEOUT)
    time.sleep(AFTER_S)  # the command stream goes on meanwhile
    check_off_and_latched(emulator, session, t0, mode)
    assert not emulator.state()['live']
    log = '\n'.join(emulator.state()['log'][-20:])
    assert 'OUTP OFF,(@1)' in log  # the reconnection forced the output off again


def test_persistent_instrument_errors_turn_the_output_off_and_latch(rig):
    emulator, driver, session = rig
    arm(emulator, driver, session)
    t0 = time.time()
    emulator.inject_error('LIST:VOLT', -222)
    session.feed(0.06, 0.7, 10.0)  # a new list is needed: the instrument refuses it
    session.wait_state(lambda s: s.state == 'fault', '-222: latched')
    emulator.write('EMUL:ERROR NONE')  # the instrument accepts lists again ...
    time.sleep(AFTER_S)                # ... and the commands keep coming
    check_off_and_latched(emulator, session, t0, '-222')
    errors = [code for code, _ in emulator.state()['errors'] if code == -222]
    assert len(errors) == 3  # three tries, then latched


def test_killed_driver_leaves_the_instrument_watchdog_to_turn_the_output_off(tmp_path):
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, **scpi_parameters(emulator, autostart=True))
    session = Session('fault_kill_client')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.feed(*COMMAND)
        wait_running(emulator, *LIST, 'list running')
        t0 = time.time()
        driver.stop(signal.SIGKILL)
        wait_for(lambda: emulator.state()['protection_latched'], 5, what='watchdog trip')
        time.sleep(AFTER_S)  # commands keep coming; nobody executes them
        state = emulator.state()
        events = events_after(state, t0)
        assert [e[1:] for e in events] == [[False, 'watchdog']], events
        assert events[0][0] - t0 <= OFF_WITHIN
        assert state['output_voltage'] == 0.0 and not state['live']
    finally:
        session.close()
        driver.stop()
        emulator.stop()
