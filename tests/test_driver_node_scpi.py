"""driver_node in its own process over DDS with the SCPI backend against the supply emulator
over TCP (its own process too): lists on the instrument, configuration errors, the watchdog
override, stop signals, persistent instrument errors. The sim backend is in
test_driver_node_sim.py, link faults in test_driver_faults.py."""
import signal
import time

import pytest
from lifecycle_msgs.msg import Transition
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from support.instruments.supply_emulator import SupplyEmulator
from support.processes import wait_for
from support.ros.driver_session import (
    TIMEOUT,
    Session,
    scpi_parameters,
    start_driver,
    wait_running,
)


@pytest.fixture(scope='class')
def scpi_setup(tmp_path_factory):
    """Emulator + driver; brought up through the lifecycle services (no autostart)."""
    log_dir = tmp_path_factory.mktemp('scpi_driver')
    emulator = SupplyEmulator(log_dir).start()
    driver = start_driver(log_dir, **scpi_parameters(emulator))
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        assert session.lifecycle_state() == 'unconfigured'
        session.send(0.06, 0.7, 12.0)
        session.wait_state(lambda s: 'unconfigured' in s.last_rejection, 'rejected while unconfigured')
        assert session.transition(Transition.TRANSITION_CONFIGURE)
        session.wait_state(lambda s: s.connected and s.state == 'inactive', 'connected, inactive')
        session.send(0.06, 0.7, 12.0)
        session.wait_state(lambda s: 'inactive' in s.last_rejection, 'rejected while inactive')
        state = emulator.state()
        assert not state['output'] and not state['running']
        assert state['wdog_enabled'] and state['wdog_delay'] == 1
        assert state['ovp_level'] == pytest.approx(20.5) and state['current_limit'] == 2.0
        assert session.transition(Transition.TRANSITION_ACTIVATE)
        assert session.lifecycle_state() == 'active'
        yield session, emulator, driver
    finally:
        session.close()
        driver.stop()
        emulator.stop()


@pytest.fixture
def scpi(scpi_setup):
    session, emulator, driver = scpi_setup
    session.ensure_active()
    time.sleep(0.1)
    session.forget()
    return scpi_setup


class TestScpiBackend:
    """One emulator and SCPI driver shared by these tests."""

    def test_scpi_command_uploads_and_runs_the_list_with_the_right_dwells(self, scpi):
        session, emulator, _ = scpi
        session.feed(0.06, 0.7, 12.0)
        state = wait_running(emulator, [12.0, 0.0], [0.042, 0.018], 'list running')
        assert state['list_count'] == 'INF' and state['volt_mode'] == 'LIST'
        assert state['fixed_voltage'] == 0.0 and state['current_limit'] == 2.0
        assert state['queued_errors'] == 0
        supply = session.wait_state(lambda s: s.running and s.measured_voltage == s.measured_voltage,
                                    'supply_state running with read-back')
        assert supply.identity.startswith('Keysight') and supply.voltage_setpoint == 12.0
        assert supply.period == pytest.approx(0.06) and supply.duty == pytest.approx(0.7)
        # A change goes out as a new list, still on the emulator's rules (no errors).
        session.feed(0.1, 0.3, 6.0)
        state = wait_running(emulator, [6.0, 0.0], [0.03, 0.07], 'changed list running')
        assert state['queued_errors'] == 0 and state['trigger_count'] >= 2
        session.stop_feeding()
        session.send(0.1, 0.3, 0.0)

    def test_scpi_limits_are_rejected_with_nothing_sent(self, scpi):
        session, emulator, _ = scpi
        session.feed(0.06, 0.5, 10.0)
        wait_running(emulator, [10.0, 0.0], [0.03, 0.03], 'list running')
        time.sleep(0.1)
        before = emulator.state()
        for command, field in (((0.06, 0.5, 25.0), 'max_voltage'), ((2.0, 0.5, 5.0), 'max_period'),
                               ((0.06, 0.0001, 5.0), 'duty')):
            since = len(session.states())
            session.send(*command)
            session.wait_state(lambda s, f=field: f in s.last_rejection, f'{field} rejection',
                               since=since)
        time.sleep(0.3)
        after = emulator.state()
        session.stop_feeding()
        session.send(0.06, 0.5, 0.0)
        assert after['setting_commands'] == before['setting_commands']
        assert after['running'] and after['list_volt'] == [10.0, 0.0]

    def test_scpi_watchdog_latches_the_output_off(self, scpi):
        session, emulator, _ = scpi
        session.feed(0.06, 0.7, 12.0)
        wait_running(emulator, [12.0, 0.0], [0.042, 0.018], 'list running')
        session.stop_feeding()
        wait_for(lambda: not emulator.state()['output'], TIMEOUT, what='output off by the watchdog')
        state = emulator.state()
        assert state['transient'] == 'idle' and state['output_voltage'] == 0.0
        assert session.wait_state(lambda s: s.stop_reason.startswith('latched: watchdog'),
                                  'stop reason')
        assert session.wait_schedule(lambda s: s.reason == 'watchdog', 'watchdog schedule')
        assert session.lifecycle_state() == 'inactive'

    def test_scpi_deactivate_turns_the_output_off_and_activate_resumes(self, scpi):
        session, emulator, _ = scpi
        session.feed(0.06, 0.7, 12.0)
        wait_running(emulator, [12.0, 0.0], [0.042, 0.018], 'list running')
        assert session.transition(Transition.TRANSITION_DEACTIVATE)
        state = emulator.state()  # deactivate returns once the off commands went out
        assert not state['output'] and state['transient'] == 'idle', (state['log'][-12:])
        assert session.lifecycle_state() == 'inactive'
        session.wait_state(lambda s: 'inactive' in s.last_rejection, 'commands rejected while inactive')
        assert not emulator.state()['output']
        assert session.transition(Transition.TRANSITION_ACTIVATE)
        wait_running(emulator, [12.0, 0.0], [0.042, 0.018], 'running again after activate')
        session.stop_feeding()
        session.send(0.06, 0.7, 0.0)

    def test_scpi_lower_limits_are_programmed_and_higher_ones_refused(self, scpi):
        session, emulator, _ = scpi
        result = session.set_double('max_voltage', 50.0)
        assert not result.successful and 'only be tightened' in result.reason
        assert session.set_double('max_current', 1.5).successful
        assert session.set_double('max_voltage', 15.0).successful
        state = wait_for(lambda: (lambda s: s if s['ovp_level'] == pytest.approx(15.5) else None)(
            emulator.state()), TIMEOUT, what='VOLT:PROT lowered')
        assert state['current_limit'] == 1.5


def test_scpi_configuration_errors_fail_configure_with_the_reason(tmp_path):
    emulator = SupplyEmulator(tmp_path).start()
    cases = [  # one of each kind; the checks themselves have unit tests
        ({'max_voltage': 30.0}, 'max_voltage 30 V above the rating of channel 1: 20.4 V'),
        ({'resource': 'TCPIP::127.0.0.1::notaport::SOCKET'}, 'SOCKET port must be 1..65535'),
        ({'instrument_watchdog_delay': 0.0}, 'set unsafe_disable_instrument_watchdog true'),
    ]
    try:
        for extra, reason in cases:
            driver = start_driver(tmp_path, **scpi_parameters(emulator, **extra))
            session = Session()
            try:
                session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
                assert not session.transition(Transition.TRANSITION_CONFIGURE), extra
                state = session.wait_state(lambda s: s.fault.startswith('configure failed'),
                                           'reported')
                assert reason in state.fault, (extra, state.fault)
                assert state.state == 'unconfigured'
                assert not session.transition(Transition.TRANSITION_ACTIVATE)
                assert not emulator.state()['output']
            finally:
                session.close()
                driver.stop()
        # Nothing listening: configure fails too (not a silent retry loop).
        resource = emulator.resource
        emulator.kill()
        driver = start_driver(tmp_path, **scpi_parameters(emulator, resource=resource))
        session = Session()
        try:
            session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
            assert not session.transition(Transition.TRANSITION_CONFIGURE)
            state = session.wait_state(lambda s: s.fault.startswith('configure failed'), 'reported')
            assert 'refused' in state.fault
        finally:
            session.close()
            driver.stop()
    finally:
        emulator.stop()


def test_scpi_watchdog_override_is_explicit_and_logged(tmp_path):
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, **scpi_parameters(
        emulator, instrument_watchdog_delay=0.0, unsafe_disable_instrument_watchdog=True,
        autostart=True))
    session = Session()
    try:
        session.wait_state(lambda s: s.connected and s.state == 'active', 'active')
        assert not emulator.state()['wdog_enabled']
        assert 'instrument watchdog NOT armed' in driver.output()
        parameter = Parameter(name='unsafe_disable_instrument_watchdog', value=ParameterValue(
            type=ParameterType.PARAMETER_BOOL, bool_value=False))
        result = session.call(SetParameters, '/driver_node/set_parameters',
                              SetParameters.Request(parameters=[parameter])).results[0]
        assert not result.successful and 'read-only' in result.reason
    finally:
        session.close()
        driver.stop()
        emulator.stop()


@pytest.fixture
def scpi_driving(tmp_path):
    """An autostarted driver on the emulator, running a 12 V list fed by the test's commands."""
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, **scpi_parameters(emulator, autostart=True))
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.feed(0.06, 0.7, 12.0)
        wait_running(emulator, [12.0, 0.0], [0.042, 0.018], 'list running')
        yield emulator, driver, session
    finally:
        session.close()
        driver.stop()
        emulator.stop()


def test_scpi_sigterm_leaves_the_output_off_and_the_watchdog_disarmed(scpi_driving):
    emulator, driver, session = scpi_driving
    assert driver.stop(signal.SIGTERM) == 0
    session.stop_feeding()
    state = emulator.state()
    assert not state['output'] and state['transient'] == 'idle'
    assert state['log'][-3:] == ['OUTP OFF,(@1)', 'VOLT:MODE FIX,(@1)', 'OUTP:PROT:WDOG OFF']
    assert not state['wdog_enabled']
    session.wait_schedule(lambda s: s.reason == 'shutdown', 'shutdown schedule')


def test_scpi_a_burst_of_stop_signals_leaves_the_output_off_and_the_node_ended(scpi_driving):
    """As when `capsubot up` is SIGKILLed: the parent-death signal can come several times in a
    row (once per exiting thread of the parent), and Ctrl-C or SIGHUP may add to it."""
    emulator, driver, session = scpi_driving
    for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP) * 70:
        driver.send_signal(signum)
    assert driver.wait(timeout=10) == 0, driver.output()[-2000:]
    session.stop_feeding()
    state = emulator.state()
    assert not state['output'] and not state['wdog_enabled'], state['log'][-6:]
    assert 'OUTP OFF,(@1)' in state['log'][-3:]


def test_scpi_persistent_instrument_errors_latch_after_three_tries(tmp_path):
    emulator = SupplyEmulator(tmp_path).start()
    driver = start_driver(tmp_path, **scpi_parameters(emulator, autostart=True))
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.connected and s.state == 'active', 'active')
        emulator.inject_error('LIST:VOLT', -222)
        session.feed(0.06, 0.7, 12.0)
        state = session.wait_state(lambda s: s.state == 'fault', 'latched')
        assert '3 instrument errors in a row' in state.stop_reason and '-222' in state.stop_reason
        time.sleep(0.5)  # commands keep coming
        emulator_state = emulator.state()
        assert not emulator_state['output'] and emulator_state['output_events'] == []
        session.stop_feeding()
        assert session.lifecycle_state() == 'inactive'
        errors = [e for e in emulator_state['errors'] if e[0] == -222]
        assert len(errors) == 3
    finally:
        session.close()
        driver.stop()
        emulator.stop()
