"""The supply without the driver: check or force its output off (no rclpy).

`capsubot up` uses it at stop, when driver_node has released the instrument
(to verify on the supply itself that the output is off) or died (to turn the
output off instead of trusting that it is). `parameters` are driver_node's
(resource, instrument_profile, channel, VISA timeouts and terminations).
"""
from __future__ import annotations

from typing import Any

from .instrument_profiles import InstrumentError, make_profile
from .transport import ConnectionFault, VisaSettings, VisaTransport, decode_escapes


def settings_from_parameters(parameters: dict) -> VisaSettings:
    """VisaSettings from driver_node parameters (missing ones take the transport defaults)."""
    keys = {'timeout': 'visa_timeout', 'open_timeout': 'visa_open_timeout',
            'query_delay': 'query_delay'}
    values: dict[str, Any] = {field: float(parameters[name]) for field, name in keys.items() if name in parameters}
    for field in ('read_termination', 'write_termination'):
        if field in parameters:
            values[field] = decode_escapes(str(parameters[field]))
    return VisaSettings(resource=str(parameters['resource']), **values)


def output_off_directly(parameters: dict, turn_off: bool) -> tuple[bool, str]:
    """(output known off, what was done and seen) on a connection of our own.

    turn_off False only asks `OUTP?`; True sends the off commands first
    (profile.emergency_off). Never raises for link or instrument problems.
    """
    try:
        settings = settings_from_parameters(parameters)
        transport = VisaTransport(settings)
        profile = make_profile(str(parameters.get('instrument_profile', 'keysight_n6700')), transport,
                               int(parameters.get('channel', 1)))
    except (KeyError, ValueError) as error:
        return False, f'cannot address the supply: {error}'
    try:
        transport.open()
        if turn_off:
            confirmed = profile.emergency_off()
            return confirmed, (f'sent output off to {settings.resource}: ' +
                               ('confirmed (OUTP? 0)' if confirmed else 'not confirmed'))
        reply = transport.query(f'OUTP? (@{profile.channel})')
        off = reply.strip() in ('0', '+0')
        return off, f'{settings.resource} reports its output {"off" if off else "ON"} (OUTP? {reply})'
    except (ConnectionFault, InstrumentError) as error:
        return False, f'could not reach {settings.resource}: {error}'
    finally:
        transport.close()
