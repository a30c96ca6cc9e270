"""Fault injection: driver_node (scpi backend) against the supply emulator while a command
stream keeps coming, as from the controller. For every fault the emulator's own record of
its output (output_events, wall-clock times) must show the output off within 1 s of the
fault, and never on again after it, also once the link has returned: the driver latched
the output off and waits to be activated again. The driver's own record (supply_state,
stamped with its clock, the same wall clock) must say so within 1 s of the fault, or of the
driver running again after it was stopped.

One emulator and one driver serve the link faults in turn (the driver is re-armed
between them, as an operator would); the driver-death and driver-stop cases have their own.
The times asserted are the emulator's and the driver's records relative to the fault, not
waits of the test.
"""
import signal
import time

import pytest
from lifecycle_msgs.msg import Transition

from support.instruments.supply_emulator import SupplyEmulator
from support.processes import wait_for
from support.ros.driver_session import (
    TIMEOUT,
    VISA_TIMEOUT,
    Session,
    scpi_parameters,
    start_driver,
    wait_running,
)

OFF_WITHIN = 1.0      # s after the fault: the acceptance criterion
SAID_WITHIN = 1.0     # s after the fault (or the driver's waking): supply_state says so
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


def stamp(state) -> float:
    return state.header.stamp.sec + state.header.stamp.nanosec * 1e-9


def said_off(session, since: float):
    """The first supply_state stamped after `since` that reports the output off or a fault."""
    return next((s for s in session.states() if stamp(s) >= since
                 and (not s.output_enabled or not s.connected or s.fault)), None)


def check_off_and_latched(emulator, session, t0: float, what: str) -> None:
    """Output off within OFF_WITHIN of t0, then never on again; supply_state said so within
    SAID_WITHIN; the driver latched."""
    events = events_after(emulator.state(), t0)
    assert events and events[0][1] is False, (what, events)
    print(f'{what}: output off {events[0][0] - t0:.3f} s after the fault ({events[0][2]})')
    assert events[0][0] - t0 <= OFF_WITHIN, (what, events[0][0] - t0, events)
    assert not any(on for _, on, _ in events), (what, events)
    said = wait_for(lambda: said_off(session, t0), TIMEOUT, what=f'{what}: supply_state')
    print(f'{what}: supply_state said so {stamp(said) - t0:.3f} s after the fault')
    assert stamp(said) - t0 <= SAID_WITHIN, (what, said)
    state = session.wait_state(lambda s: s.state == 'fault', f'{what}: latched')
    assert state.stop_reason.startswith('latched:') and not state.running, state
    assert session.lifecycle_state() == 'inactive'


@pytest.mark.parametrize('mode, reply_delay', [
    ('DROP', None), ('REFUSE', None), ('HANG', None), ('MUTE', None), ('GARBAGE', None),
    ('SLOW', None), ('SILENT_ACCEPT', None),
    # Replies that come, but too late to be supervised, however close to visa_timeout:
    ('SLOW', 0.9 * VISA_TIMEOUT), ('SLOW', 1.0 * VISA_TIMEOUT), ('SLOW', 1.1 * VISA_TIMEOUT),
])
def test_link_fault_turns_the_output_off_and_it_stays_off_after_the_link_returns(
        rig, mode, reply_delay):
    emulator, driver, session = rig
    arm(emulator, driver, session)
    t0 = emulator.fault(mode, FAULT_S, reply_delay=reply_delay)
    if reply_delay is not None:
        mode = f'{mode} {reply_delay / VISA_TIMEOUT:.1f} x visa_timeout'
    session.wait_state(lambda s: not s.connected, f'{mode}: fault seen by the driver')
    wait_for(lambda: emulator.state()['fault_mode'] == 'NONE', FAULT_S + 5, what='link back')
    session.wait_state(lambda s: s.connected, f'{mode}: reconnected', timeout=TIMEOUT)
    time.sleep(AFTER_S)  # the command stream goes on meanwhile
    check_off_and_latched(emulator, session, t0, mode)
    assert not emulator.state()['live']
    log = '\n'.join(emulator.state()['log'][-20:])
    assert 'OUTP OFF,(@1)' in log  # the reconnection forced the output off again


def test_silent_accept_the_driver_sends_the_off_on_a_fresh_connection_before_the_watchdog(rig):
    """Nothing is read while the fault lasts (0.75 s, shorter than the 1 s watchdog): the
    driver's supervision deadline has found the link lost and written the off commands on a
    fresh connection meanwhile, so they are the first thing the supply executes."""
    emulator, driver, session = rig
    arm(emulator, driver, session)
    length = 0.75
    t0 = emulator.fault('SILENT_ACCEPT', length)
    wait_for(lambda: events_after(emulator.state(), t0), 5, what='the output off')
    check_off_and_latched(emulator, session, t0, 'SILENT_ACCEPT 0.75 s')
    executed = [t for t, command in emulator.state()['channel_log']
                if command == 'OUTP OFF,(@1)' and t >= t0]
    # Queued during the fault: executed as it ends (the reconnection's own OUTP OFF comes
    # only after the quiet time, 1.5 s after the last I/O).
    assert executed and executed[0] - t0 <= length + 0.3, executed
    first_off = events_after(emulator.state(), t0)[0]
    assert first_off[0] - t0 <= OFF_WITHIN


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


@pytest.fixture
def driving(tmp_path):
    """An emulator and a driver of its own, the commanded list running; in a namespace of
    its own, apart from the rig's driver (alive until the end of the module)."""
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, namespace='/own', **scpi_parameters(emulator, autostart=True))
    session = Session('fault_own_driver_client', namespace='/own')
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.feed(*COMMAND)
        wait_running(emulator, *LIST, 'list running')
        yield emulator, driver, session
    finally:
        session.close()
        driver.stop()
        emulator.stop()


def test_a_stopped_driver_reads_back_on_waking_and_says_so_at_once(driving):
    """SIGSTOP for 3 s: the supply's watchdog turns the output off; on SIGCONT the driver
    reads back first and says what the output does within 1 s, connected, without blocking;
    once re-armed it drives again."""
    emulator, driver, session = driving
    t0 = time.time()
    driver.send_signal(signal.SIGSTOP)
    wait_for(lambda: emulator.state()['protection_latched'], 5, what='watchdog trip')
    time.sleep(max(0.0, 3.0 - (time.time() - t0)))
    woken = time.time()
    driver.send_signal(signal.SIGCONT)
    said = wait_for(lambda: next((s for s in session.states() if stamp(s) >= woken
                                  and not s.output_enabled), None),
                    TIMEOUT, what='supply_state saying the output is off, on waking')
    state = session.wait_state(lambda s: s.state == 'fault', 'latched after waking')
    events = events_after(emulator.state(), t0)
    print(f'SIGSTOP: output off {events[0][0] - t0:.3f} s after the stop ({events[0][2]}); '
          f'supply_state said so {stamp(said) - woken:.3f} s after SIGCONT: {said.fault}')
    assert [e[1:] for e in events[:1]] == [[False, 'watchdog']], events
    assert events[0][0] - t0 <= OFF_WITHIN + 0.005, events  # + a read-back in flight
    assert stamp(said) - woken <= SAID_WITHIN, said
    assert said.connected and not said.output_enabled and not said.running, said
    assert state.connected and not state.output_enabled, state
    after = [s for s in session.states() if stamp(s) >= woken]
    assert not any(s.output_enabled and not s.fault for s in after), after
    output = driver.output()
    assert 'could not confirm' not in output and 'not connected' not in output, output[-3000:]
    assert session.transition(Transition.TRANSITION_ACTIVATE)  # re-armed, as an operator
    wait_running(emulator, *LIST, 'the list running again after the re-arm')


@pytest.mark.parametrize('resource, why', [
    ('TCPIP0::127.0.0.1:5025:SOCKET', "the host '127.0.0.1:5025:SOCKET' is not a host name"),
    ('TCPIP0::127.0.0.1::5025', "'5025' stands where a VXI-11/HiSLIP device name"),
])
def test_a_malformed_resource_is_refused_at_configure_with_the_accepted_forms(
        tmp_path, resource, why):
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, **{**scpi_parameters(emulator, autostart=True),
                                       'resource': resource})
    try:
        assert driver.wait(timeout=TIMEOUT) == 1  # autostart: configure failed
        output = driver.output()
        assert f"configure failed: resource {resource!r} is malformed: {why}" in output, output
        assert 'accepted forms: TCPIP[board]::HOST::PORT::SOCKET' in output
        assert emulator.state()['setting_commands'] == 0  # nothing reached any supply
    finally:
        driver.stop()
        emulator.stop()


def test_killed_driver_leaves_the_instrument_watchdog_to_turn_the_output_off(driving):
    emulator, driver, _ = driving
    t0 = time.time()
    driver.stop(signal.SIGKILL)
    wait_for(lambda: emulator.state()['protection_latched'], 5, what='watchdog trip')
    time.sleep(AFTER_S)  # commands keep coming; nobody executes them
    state = emulator.state()
    events = events_after(state, t0)
    assert [e[1:] for e in events] == [[False, 'watchdog']], events
    assert events[0][0] - t0 <= OFF_WITHIN
    assert state['output_voltage'] == 0.0 and not state['live']
