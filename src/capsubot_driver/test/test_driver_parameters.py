"""driver_node's parameter rules, backend checks and report, without ROS."""
import math
import types

import pytest

from capsubot_driver.backend_setup import build_backend, watchdog_problem
from capsubot_driver.backends import BackendStatus, SimBackend
from capsubot_driver.driver_parameters import PARAMETERS, runtime_change_problem, scpi_configuration_problem
from capsubot_driver.driver_status import ERROR, OK, STALE, WARN, DriverReport

VALUES = {**PARAMETERS.defaults(), 'use_sim_time': False}


@pytest.mark.parametrize('updates, problem', [
    ({'max_voltage': 12.0, 'min_period': 0.02, 'max_period': 0.5}, ''),
    ({'max_voltage': 25.0}, 'max_voltage 25 V is above the current 20 V: limits can only be '
                            'tightened at run time'),
    ({'min_period': 0.005}, 'min_period 0.005 s is below the current 0.01 s'),
    ({'min_period': 5.0}, 'max_period (1.0 s) must be >= min_period (5.0 s)'),
    ({'max_current': 3.0}, 'max_current 3 A is above the current 2 A'),
    ({'max_current': 1.0}, ''),
    ({'command_timeout': 0.3}, ''),
    ({'command_timeout': 0.9}, 'the watchdog can only be shortened at run time (now 0.5 s'),
    ({'command_timeout': math.nan}, 'the watchdog can only be shortened'),
    ({'schedule_lead_time': 0.1}, ''),
    ({'use_sim_time': True}, ''),
])
def test_at_run_time_limits_only_tighten_and_the_watchdog_only_shortens(updates, problem):
    found = runtime_change_problem(VALUES, updates)
    assert (problem in found and found) if problem else found == ''


def test_use_sim_time_stays_with_a_real_supply():
    values = {**VALUES, 'backend': 'scpi'}
    assert 'cannot change at run time with the scpi backend' in runtime_change_problem(
        values, {'use_sim_time': True})
    assert runtime_change_problem(values, {'use_sim_time': False}) == ''


@pytest.mark.parametrize('changes, problem', [
    ({}, ''),
    ({'use_sim_time': True}, 'use_sim_time must be false'),
    ({'command_timeout': 2.0}, 'command_timeout 2 s: with a real supply at most 1 s'),
    ({'reconnect_initial_backoff': 9.0}, 'reconnect_initial_backoff must be <= reconnect_max'),
])
def test_a_real_supply_needs_the_wall_clock_and_a_short_watchdog(changes, problem):
    found = scpi_configuration_problem({**VALUES, 'backend': 'scpi', **changes})
    assert (problem in found and found) if problem else found == ''


def test_the_instrument_watchdog_is_mandatory_and_must_be_fed():
    profile = types.SimpleNamespace(watchdog_problem=lambda delay: '')
    assert watchdog_problem(VALUES, profile) == ''
    assert 'set unsafe_disable_instrument_watchdog true' in watchdog_problem(
        {**VALUES, 'instrument_watchdog_delay': 0.0}, profile)
    assert watchdog_problem({**VALUES, 'instrument_watchdog_delay': 0.0,
                             'unsafe_disable_instrument_watchdog': True}, profile) == ''
    assert 'too slow to keep the instrument watchdog' in watchdog_problem(
        {**VALUES, 'readback_rate': 1.0}, profile)
    whole = types.SimpleNamespace(watchdog_problem=lambda delay: 'whole seconds')
    assert watchdog_problem({**VALUES, 'instrument_watchdog_delay': 1.5}, whole) == 'whole seconds'


def test_the_sim_backend_executes_the_namespaced_schedule_and_scpi_checks_come_first():
    backend = build_backend(VALUES, '/rail1/capsubot/schedule', print, print)
    assert isinstance(backend, SimBackend)
    with pytest.raises(ValueError, match='use_sim_time must be false'):
        build_backend({**VALUES, 'backend': 'scpi', 'use_sim_time': True}, '', print, print)
    with pytest.raises(ValueError, match='port'):
        build_backend({**VALUES, 'backend': 'scpi', 'resource': 'TCPIP::h::x::SOCKET'}, '',
                      print, print)


def test_the_old_parameter_name_is_retired_with_a_hint():
    retired = PARAMETERS.retired_name('profile')
    assert retired.new == 'instrument_profile' and 'profile' not in PARAMETERS
    assert PARAMETERS['instrument_profile'].choices == ('keysight_n6700',)


def report(status=None, **kwargs):
    fields = dict(lifecycle='active', latched='', configure_error='', status=status, values=VALUES)
    fields.update(kwargs)
    return DriverReport(**fields)


def test_what_the_driver_reports_is_what_the_output_does():
    connected = BackendStatus('sim', '/capsubot/schedule', connected=True, running=True)
    assert report(connected).state() == 'active'
    assert report(connected).verdict() == (OK, 'active, output running')
    lost = BackendStatus('scpi', 'TCPIP::h::5025::SOCKET', connected=False, fault='timeout')
    assert report(lost).state() == 'fault' and report(lost).fault() == 'timeout'
    assert report(lost).verdict() == (ERROR, 'not connected: timeout')
    latched = report(connected, lifecycle='inactive', latched='watchdog: no command for 0.50 s')
    assert latched.state() == 'fault' and latched.fault() == 'watchdog: no command for 0.50 s'
    assert latched.verdict()[0] == ERROR
    limited = BackendStatus('scpi', 'r', connected=True, current_limited=True)
    assert report(limited).verdict() == (WARN, 'supply in current limit')


def test_without_a_backend_the_report_says_why():
    failed = report(lifecycle='unconfigured', configure_error='refused')
    assert failed.fault() == 'configure failed: refused'
    assert failed.verdict() == (ERROR, 'configure failed: refused')
    assert report(lifecycle='unconfigured').verdict() == (STALE, 'unconfigured: no backend')
    assert report().resource('/capsubot/schedule') == '/capsubot/schedule'
    scpi = report(values={**VALUES, 'backend': 'scpi'})
    assert scpi.resource('/capsubot/schedule') == VALUES['resource']
    values = report().diagnostic_values()
    assert values['measured_voltage'] == 'nan' and values['max_voltage'] == '20 V'
    assert values['connected'] == 'False' and values['output_known'] == 'True'
    assert values['supervision_deadline'] == '0.5 s' and values['late_cause'] == ''
