"""driver_node's output backend, built from its parameter values at configure (no rclpy).

The sim backend hands the schedule to the simulator of the node's namespace. The scpi
backend is checked first, so that configure fails with the reason and nothing reaches the
supply: the parameter rules (driver_parameters.scpi_configuration_problem), the resource
string, and the instrument watchdog, which is mandatory (delay 0 only with
unsafe_disable_instrument_watchdog) and must be kept fed and meaningful by the read-back rate
and the supervision deadline (core.watchdog_timing_problem).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from .backends import OutputBackend, ScpiBackend, SimBackend
from .core import watchdog_timing_problem
from .driver_parameters import scpi_configuration_problem
from .scpi.instrument_profiles import SupplySetup, make_profile
from .scpi.transport import VisaSettings, VisaTransport, check_resource, decode_escapes

WATCHDOG_DISARMED_WARNING = ('instrument watchdog NOT armed (unsafe_disable_instrument_watchdog): '
                             'the output stays on if this node, its host or the link dies')


def watchdog_problem(values: Mapping[str, Any], profile) -> str:
    """Why the instrument watchdog settings are refused, '' when they are fine (delay 0 with
    the unsafe override is fine: the caller warns)."""
    delay = values['instrument_watchdog_delay']
    if delay == 0.0 and not values['unsafe_disable_instrument_watchdog']:
        return ('instrument_watchdog_delay 0 would leave the supply on if the driver dies: give '
                'a delay (e.g. 1.0 s) or set unsafe_disable_instrument_watchdog true')
    return profile.watchdog_problem(delay) or watchdog_timing_problem(
        delay, 1.0 / values['readback_rate'], values['supervision_deadline'], values['query_delay'])


def build_backend(values: Mapping[str, Any], schedule_topic: str, log: Callable[[str], None],
                  warn: Callable[[str], None]) -> OutputBackend:
    """The backend `values['backend']` names; ValueError with the reason when the scpi
    settings are refused (module docstring). `schedule_topic`: the simulator's, fully
    qualified; `log` and `warn` report the backend's progress."""
    if values['backend'] == 'sim':
        return SimBackend(schedule_topic)
    problem = scpi_configuration_problem(values)
    if problem:
        raise ValueError(problem)
    check_resource(values['resource'])
    settings = VisaSettings(
        resource=values['resource'], timeout=values['visa_timeout'],
        open_timeout=values['visa_open_timeout'],
        read_termination=decode_escapes(values['read_termination']),
        write_termination=decode_escapes(values['write_termination']),
        query_delay=values['query_delay'])
    transport = VisaTransport(settings)
    profile = make_profile(values['instrument_profile'], transport, values['channel'])
    problem = watchdog_problem(values, profile)
    if problem:
        raise ValueError(problem)
    if values['instrument_watchdog_delay'] == 0.0:
        warn(WATCHDOG_DISARMED_WARNING)
    setup = SupplySetup(channel=values['channel'], max_voltage=values['max_voltage'],
                        max_current=values['max_current'],
                        watchdog_delay=values['instrument_watchdog_delay'],
                        ovp_margin=values['ovp_margin'],
                        shared_instrument=values['shared_instrument'])
    return ScpiBackend(transport, profile, setup, readback_period=1.0 / values['readback_rate'],
                       reconnect_initial=values['reconnect_initial_backoff'],
                       reconnect_max=values['reconnect_max_backoff'],
                       supervision_deadline=values['supervision_deadline'], log=log, warn=warn)
