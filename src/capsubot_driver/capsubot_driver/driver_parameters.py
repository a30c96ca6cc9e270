"""driver_node's parameters: the spec table, the configuration checks at configure and the
run-time rules (no rclpy).

The table (capsubot_common.parameters) gives the declarations, --help and the generated
docs. On top of the ranges: at configure, `scpi_configuration_problem` checks what a real
supply needs; at run time `runtime_change_problem` lets limits only tighten and the
command watchdog only shorten (a ROS tool may never loosen a limit or disable a watchdog).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from capsubot_common.parameters import BOOL, DOUBLE, INTEGER, STRING, ParameterSpec, ParameterTable, RetiredName

from .backends.supervision import DEFAULT_SUPERVISION_DEADLINE
from .core import Limits
from .scpi.instrument_profiles import profile_names

MAX_SUPPLY_COMMAND_TIMEOUT = 1.0  # s: the command watchdog with a real supply (wall clock)
LIMIT_NAMES = ('max_voltage', 'min_period', 'max_period')
BACKENDS = ('sim', 'scpi')

PARAMETERS = ParameterTable('driver_node', 'capsubot_driver', (
    ParameterSpec('backend', STRING, 'sim', '',
                  "output backend: 'sim' (the simulator executes the schedule) or 'scpi' (a "
                  'programmable supply over PyVISA)', choices=BACKENDS, read_only=True),
    ParameterSpec('resource', STRING, 'TCPIP::127.0.0.1::5025::SOCKET', '',
                  'VISA resource string of the supply (TCPIP SOCKET/INSTR, ASRL, USB); scpi '
                  'backend', read_only=True),
    ParameterSpec('instrument_profile', STRING, 'keysight_n6700', '',
                  'how the supply is programmed (its SCPI family)',
                  choices=tuple(profile_names()), read_only=True),
    ParameterSpec('channel', INTEGER, 1, '', 'output channel of the supply (SCPI channel list '
                  '(@n))', range=(1, 4), read_only=True),
    ParameterSpec('shared_instrument', BOOL, False, '',
                  'other drivers drive other channels of the same instrument (one VISA session '
                  'each): lists run a finite LIST:COUN re-armed by this driver, so its channel '
                  'returns to 0 V within instrument_watchdog_delay if it dies (the I/O watchdog '
                  'is global: the other drivers feed it), and the watchdog is never disarmed '
                  'on close', read_only=True),
    ParameterSpec('step', DOUBLE, 0.001, 's', 'time step of the supply schedule grid (paper '
                  'sect. 6.1: 1 ms)', range=(1e-6, 1.0), read_only=True),
    ParameterSpec('max_voltage', DOUBLE, 20.0, 'V', 'highest amplitude accepted; checked '
                  'against the instrument rating; can only be lowered at run time',
                  range=(0.001, 1000.0)),
    ParameterSpec('max_current', DOUBLE, 2.0, 'A', 'current limit programmed into the supply '
                  '(CURR); can only be lowered at run time', range=(0.001, 1000.0)),
    ParameterSpec('ovp_margin', DOUBLE, 0.5, 'V', "the supply's over-voltage protection "
                  '(VOLT:PROT) is set to max_voltage + ovp_margin', range=(0.0, 100.0),
                  read_only=True),
    ParameterSpec('min_period', DOUBLE, 0.01, 's', 'shortest PWM period accepted; can only be '
                  'raised at run time', range=(1e-6, 1000.0)),
    ParameterSpec('max_period', DOUBLE, 1.0, 's', 'longest PWM period accepted; can only be '
                  'lowered at run time', range=(1e-6, 1000.0)),
    ParameterSpec('command_timeout', DOUBLE, 0.5, 's', 'ROS time without an accepted command '
                  'before the output is latched off (the commander went silent); at most '
                  f'{MAX_SUPPLY_COMMAND_TIMEOUT:g} s with the scpi backend; can only be '
                  'shortened at run time', range=(0.02, 10.0)),
    ParameterSpec('schedule_lead_time', DOUBLE, 0.03, 's', 'earliest start of a new schedule '
                  'after the command (time for the schedule to reach its executor: DDS, the '
                  'SCPI upload)', range=(0.0, 1.0)),
    ParameterSpec('readback_rate', DOUBLE, 5.0, 'Hz', 'measured voltage/current read-back '
                  '(keeps the instrument watchdog fed) and periodic supply_state',
                  range=(0.1, 100.0), read_only=True),
    ParameterSpec('instrument_watchdog_delay', DOUBLE, 1.0, 's', 'the supply turns its output '
                  'off by itself after this long without SCPI I/O (driver, host or link dead); '
                  'whole seconds on the N6700; 0 only with unsafe_disable_instrument_watchdog',
                  range=(0.0, 3600.0), read_only=True),
    ParameterSpec('unsafe_disable_instrument_watchdog', BOOL, False, '',
                  'allow instrument_watchdog_delay 0: the output then stays on if the driver '
                  'dies (logged at every configure)', read_only=True),
    ParameterSpec('reconnect_initial_backoff', DOUBLE, 0.2, 's', 'first wait before '
                  'reconnecting after a fault (doubles per failure)', range=(0.01, 60.0),
                  read_only=True),
    ParameterSpec('reconnect_max_backoff', DOUBLE, 5.0, 's', 'longest wait between '
                  'reconnection attempts', range=(0.01, 600.0), read_only=True),
    ParameterSpec('supervision_deadline', DOUBLE, DEFAULT_SUPERVISION_DEADLINE, 's',
                  'while the output may be on, how stale the last confirmed reply of the supply '
                  '(read-back or error check, counted from when it was asked) may be: a supply '
                  'that answers later, or not at all, is a lost link (output off on a fresh '
                  'connection, latched), whatever visa_timeout is; 1/readback_rate + '
                  'supervision_deadline must stay below instrument_watchdog_delay',
                  range=(0.05, 60.0), read_only=True),
    ParameterSpec('visa_timeout', DOUBLE, 0.5, 's', 'I/O timeout of each SCPI read/write (while '
                  'the output may be on, supervision_deadline cuts it short)',
                  range=(0.01, 60.0), read_only=True),
    ParameterSpec('visa_open_timeout', DOUBLE, 1.0, 's', 'timeout to open the VISA session',
                  range=(0.01, 60.0), read_only=True),
    ParameterSpec('read_termination', STRING, '\\n', '', 'reply termination (escapes such as '
                  '\\n, \\r\\n allowed)', read_only=True),
    ParameterSpec('write_termination', STRING, '\\n', '', 'command termination (escapes '
                  'allowed)', read_only=True),
    ParameterSpec('query_delay', DOUBLE, 0.0, 's', 'between writing a query and reading its '
                  'reply', range=(0.0, 10.0), read_only=True),
    ParameterSpec('autostart', BOOL, False, '', 'configure and activate on start (no lifecycle '
                  'supervisor needed)', read_only=True),
), retired=(RetiredName('profile', 'instrument_profile',
                        'an instrument profile, not a velocity profile'),))


def limits(values: Mapping[str, Any], updates: Mapping[str, Any] | None = None) -> Limits:
    """The command limits of `values`, with `updates` applied."""
    merged = {name: values[name] for name in LIMIT_NAMES}
    merged.update({k: v for k, v in (updates or {}).items() if k in merged})
    return Limits(**merged)


def scpi_configuration_problem(values: Mapping[str, Any]) -> str:
    """Why these values cannot drive a real supply ('' when they can): wall-clock time, the
    command watchdog within MAX_SUPPLY_COMMAND_TIMEOUT, the reconnection back-off in order."""
    if values['use_sim_time']:
        return 'the scpi backend runs in wall-clock time: use_sim_time must be false'
    if values['command_timeout'] > MAX_SUPPLY_COMMAND_TIMEOUT:
        return (f'command_timeout {values["command_timeout"]:g} s: with a real supply at most '
                f'{MAX_SUPPLY_COMMAND_TIMEOUT:g} s, so that a lost commander turns the output '
                'off within 1 s')
    if values['reconnect_initial_backoff'] > values['reconnect_max_backoff']:
        return 'reconnect_initial_backoff must be <= reconnect_max_backoff'
    return ''


def runtime_change_problem(values: Mapping[str, Any], updates: Mapping[str, Any]) -> str:
    """Why the run-time change `updates` of the current `values` is refused, '' when it is
    allowed: limits only tighten, the command watchdog only shortens (never 0), use_sim_time
    stays with the scpi backend (the supply runs on the wall clock)."""
    try:
        loosening = limits(values).loosening(limits(values, updates))
    except ValueError as error:  # limits that contradict each other
        return str(error)
    if loosening:
        return (f'{loosening}: limits can only be tightened at run time (restart driver_node '
                'with the new limit in its parameter file)')
    if 'max_current' in updates and updates['max_current'] > values['max_current']:
        return (f'max_current {updates["max_current"]:g} A is above the current '
                f'{values["max_current"]:g} A: limits can only be tightened at run time')
    if 'command_timeout' in updates:
        value = updates['command_timeout']
        if not (math.isfinite(value) and 0.0 < value <= values['command_timeout']):
            return (f'command_timeout {value!r} s: the watchdog can only be shortened at run '
                    f'time (now {values["command_timeout"]:g} s, never 0)')
    if 'schedule_lead_time' in updates and not (
            math.isfinite(updates['schedule_lead_time']) and updates['schedule_lead_time'] >= 0.0):
        return f'schedule_lead_time must be >= 0 s, got {updates["schedule_lead_time"]!r}'
    if ('use_sim_time' in updates and values['backend'] == 'scpi'
            and updates['use_sim_time'] != values['use_sim_time']):
        return ('use_sim_time cannot change at run time with the scpi backend (the supply runs '
                'on the wall clock)')
    return ''
