"""The command table of the emulated supply: every SCPI command and query it executes, and the
vendor test hooks (EMUL:...), each checking its parameters as the instrument does."""
from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING

from support.instruments.scpi_syntax import ERROR_TEXT, ScpiError, boolean, compile_pattern, no_args, nr3, number, one
from support.instruments.supply_channel import (
    INFINITE_COUNT,
    MAX_DWELL_S,
    MAX_LIST_COUNT,
    MAX_LIST_STEPS,
    idle,
    rounded_dwell,
)

if TYPE_CHECKING:
    from support.instruments.supply_instrument import Instrument

FAULT_MODES = ('NONE', 'DROP', 'REFUSE', 'HANG', 'MUTE', 'GARBAGE', 'SLOW', 'SILENT_ACCEPT')
# STATus:OPERation condition bits (N6700).
OPER_CV, OPER_CC, OPER_OFF, OPER_WTG_TRAN, OPER_TRAN_ACTIVE = 1, 2, 4, 16, 64
# STATus:QUEStionable condition bit for a latched protection (emulator choice).
QUES_PROTECTION = 1 << 11


def command_table(instrument: Instrument) -> list:
    """(compiled header pattern, is a query, handler(channels, args, now_ns, client)) of every command."""
    entries = []

    def command(pattern: str, query: bool = False):
        def register(handler):
            entries.append((compile_pattern(pattern), query, handler))
            return handler
        return register

    @command('*IDN', query=True)
    def _(channels, args, now, client):
        return f'Keysight Technologies,{instrument.model},MY00000042,EMULATOR.1'

    @command('*RST')
    def _(channels, args, now, client):
        for channel in instrument.channels:
            channel.reset()
        instrument.wdog_enabled, instrument.wdog_delay, instrument.wdog_tripped_at = False, 60, None

    @command('*CLS')
    def _(channels, args, now, client):
        instrument.errors.clear()

    @command('*OPC', query=True)
    def _(channels, args, now, client):
        return '1'

    @command('*TRG')
    def _(channels, args, now, client):
        armed = [c for c in instrument.channels if c.transient == 'initiated'
                 and c.trigger_source == 'BUS']
        if not armed:
            raise ScpiError(-211, 'no transient system initiated')
        for channel in armed:
            channel.transient = 'running'
            channel.trigger_monotonic_ns = now
            channel.triggered_at = time.time()
            channel.trigger_count += 1

    @command('TRIGger:TRANsient[:IMMediate]')
    def _(channels, args, now, client):
        no_args(args)
        selected = instrument.select_channels(channels)
        idle = [c.number for c in selected if c.transient != 'initiated']
        if idle:
            raise ScpiError(-211, f'channel(s) {idle} not initiated')
        for channel in selected:
            channel.transient = 'running'
            channel.trigger_monotonic_ns = now
            channel.triggered_at = time.time()
            channel.trigger_count += 1
            channel.triggered_by_command += 1

    @command('SYSTem:ERRor[:NEXT]', query=True)
    def _(channels, args, now, client):
        if not instrument.errors:
            return '+0,"No error"'
        code, text = instrument.errors.popleft()
        return f'{code:+d},"{text}"'

    def level(attribute: str, maximum: str, units: str, what: str):
        def setter(channels, args, now, client):
            for channel in instrument.select_channels(channels):
                value = number(one(args), 0.0, getattr(channel, maximum), what, units)
                setattr(channel, attribute, value)

        def getter(channels, args, now, client):
            replies = []
            for channel in instrument.select_channels(channels):
                choice = args[0].upper() if args else ''
                if choice in ('MAX', 'MAXIMUM'):
                    replies.append(nr3(getattr(channel, maximum)))
                elif choice in ('MIN', 'MINIMUM'):
                    replies.append(nr3(0.0))
                elif choice:
                    raise ScpiError(-224, choice)
                else:
                    replies.append(nr3(getattr(channel, attribute)))
            return ','.join(replies)
        return setter, getter

    volt_set, volt_get = level('voltage', 'voltage_max', 'V', 'voltage')
    curr_set, curr_get = level('current_limit', 'current_max', 'A', 'current')
    volt_pattern = '[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]'
    curr_pattern = '[SOURce:]CURRent[:LEVel][:IMMediate][:AMPLitude]'
    command(volt_pattern)(volt_set)
    command(volt_pattern, query=True)(volt_get)
    command(curr_pattern)(curr_set)
    command(curr_pattern, query=True)(curr_get)

    ovp_pattern = '[SOURce:]VOLTage:PROTection[:LEVel]'

    @command(ovp_pattern)
    def _(channels, args, now, client):
        for channel in instrument.select_channels(channels):
            channel.ovp_level = number(one(args), 0.0, channel.ovp_max,
                                             'over-voltage protection', 'V')

    @command(ovp_pattern, query=True)
    def _(channels, args, now, client):
        replies = []
        for channel in instrument.select_channels(channels):
            choice = args[0].upper() if args else ''
            if choice in ('MAX', 'MAXIMUM'):
                replies.append(nr3(channel.ovp_max))
            elif choice in ('MIN', 'MINIMUM'):
                replies.append(nr3(0.0))
            elif choice:
                raise ScpiError(-224, choice)
            else:
                replies.append(nr3(channel.ovp_level))
        return ','.join(replies)

    @command('[SOURce:]VOLTage:MODE')
    def _(channels, args, now, client):
        choice = one(args).upper()
        modes = {'FIX': 'FIX', 'FIXED': 'FIX', 'LIST': 'LIST'}
        if choice not in modes:
            raise ScpiError(-224, f'VOLT:MODE {choice} (emulated: FIXed|LIST)')
        for channel in instrument.select_channels(channels):
            idle(channel, 'VOLT:MODE')
            channel.volt_mode = modes[choice]

    @command('[SOURce:]VOLTage:MODE', query=True)
    def _(channels, args, now, client):
        return ','.join(c.volt_mode for c in instrument.select_channels(channels))

    @command('[SOURce:]LIST:VOLTage[:LEVel]')
    def _(channels, args, now, client):
        if not args:
            raise ScpiError(-109, 'LIST:VOLT values')
        if len(args) > MAX_LIST_STEPS:
            raise ScpiError(-223, f'{len(args)} list steps > {MAX_LIST_STEPS}')
        for channel in instrument.select_channels(channels):
            values = [number(a, 0.0, channel.voltage_max, 'list voltage', 'V') for a in args]
            idle(channel, 'LIST:VOLT')
            channel.list_volt = values

    @command('[SOURce:]LIST:VOLTage[:LEVel]', query=True)
    def _(channels, args, now, client):
        (channel,) = instrument.select_channels(channels)
        return ','.join(nr3(v) for v in channel.list_volt)

    @command('[SOURce:]LIST:VOLTage:POINts', query=True)
    def _(channels, args, now, client):
        return ','.join(str(len(c.list_volt)) for c in instrument.select_channels(channels))

    @command('[SOURce:]LIST:DWELl')
    def _(channels, args, now, client):
        if not args:
            raise ScpiError(-109, 'LIST:DWEL values')
        if len(args) > MAX_LIST_STEPS:
            raise ScpiError(-223, f'{len(args)} list steps > {MAX_LIST_STEPS}')
        values = [rounded_dwell(number(a, 0.0, MAX_DWELL_S, 'dwell', 'S'))
                  for a in args]
        for channel in instrument.select_channels(channels):
            idle(channel, 'LIST:DWEL')
            channel.list_dwel = values

    @command('[SOURce:]LIST:DWELl', query=True)
    def _(channels, args, now, client):
        (channel,) = instrument.select_channels(channels)
        return ','.join(nr3(v) for v in channel.list_dwel)

    @command('[SOURce:]LIST:DWELl:POINts', query=True)
    def _(channels, args, now, client):
        return ','.join(str(len(c.list_dwel)) for c in instrument.select_channels(channels))

    @command('[SOURce:]LIST:COUNt')
    def _(channels, args, now, client):
        text = one(args)
        if text.upper() in ('INF', 'INFINITY'):
            count = INFINITE_COUNT
        else:
            count = number(text, 1, MAX_LIST_COUNT, 'list count')
            if count != int(count):
                raise ScpiError(-222, f'list count {count:g} not a whole number')
        for channel in instrument.select_channels(channels):
            idle(channel, 'LIST:COUN')
            channel.list_count = count

    @command('[SOURce:]LIST:COUNt', query=True)
    def _(channels, args, now, client):
        return ','.join('9.9E+37' if c.list_count >= INFINITE_COUNT else str(int(c.list_count))
                        for c in instrument.select_channels(channels))

    @command('[SOURce:]LIST:STEP')
    def _(channels, args, now, client):
        choice = one(args).upper()
        if choice not in ('AUTO', 'ONCE'):
            raise ScpiError(-224, choice)
        if choice == 'ONCE':
            raise ScpiError(-221, 'LIST:STEP ONCE is not emulated')
        for channel in instrument.select_channels(channels):
            idle(channel, 'LIST:STEP')
            channel.list_step = choice

    @command('[SOURce:]LIST:TERMinate:LAST')
    def _(channels, args, now, client):
        value = boolean(one(args))
        if value:
            raise ScpiError(-221, 'LIST:TERM:LAST ON is not emulated')
        for channel in instrument.select_channels(channels):
            channel.list_term_last = value

    @command('TRIGger:TRANsient:SOURce')
    def _(channels, args, now, client):
        choice = one(args).upper()
        sources = {'BUS': 'BUS', 'IMM': 'IMM', 'IMMEDIATE': 'IMM', 'EXT': 'EXT',
                   'EXTERNAL': 'EXT'}
        if choice not in sources:
            raise ScpiError(-224, choice)
        for channel in instrument.select_channels(channels):
            channel.trigger_source = sources[choice]

    @command('TRIGger:TRANsient:SOURce', query=True)
    def _(channels, args, now, client):
        return ','.join(c.trigger_source for c in instrument.select_channels(channels))

    @command('INITiate[:IMMediate]:TRANsient')
    def _(channels, args, now, client):
        no_args(args)
        for channel in instrument.select_channels(channels):
            if channel.transient != 'idle':
                raise ScpiError(-213, f'transient system already {channel.transient}')
            if channel.volt_mode != 'LIST':
                raise ScpiError(-221, 'INIT:TRAN needs VOLT:MODE LIST (emulated)')
            lengths = {len(channel.list_volt), len(channel.list_dwel)} - {1}
            if len(lengths) > 1:
                raise ScpiError(-221, f'list lengths differ: volt {len(channel.list_volt)}, '
                                      f'dwell {len(channel.list_dwel)}')
            if channel.trigger_source == 'IMM':
                channel.transient = 'running'
                channel.trigger_monotonic_ns = now
                channel.triggered_at = time.time()
                channel.trigger_count += 1
            else:
                channel.transient = 'initiated'

    @command('ABORt:TRANsient')
    def _(channels, args, now, client):
        no_args(args)
        for channel in instrument.select_channels(channels):
            channel.transient = 'idle'

    @command('OUTPut[:STATe]')
    def _(channels, args, now, client):
        value = boolean(one(args))
        for channel in instrument.select_channels(channels):
            channel.output_on = value

    @command('OUTPut[:STATe]', query=True)
    def _(channels, args, now, client):
        return ','.join('1' if c.output_on else '0' for c in instrument.select_channels(channels))

    @command('OUTPut:PROTection:CLEar')
    def _(channels, args, now, client):
        for channel in instrument.select_channels(channels):
            channel.protection_latched, channel.protection = False, ''
        if not any(c.protection_latched for c in instrument.channels):
            instrument.wdog_tripped_at = None

    @command('OUTPut:PROTection:WDOG[:STATe]')
    def _(channels, args, now, client):
        enable = boolean(one(args))
        if enable and not instrument.wdog_enabled:
            instrument.last_io_ns = now  # arming starts the delay afresh
        instrument.wdog_enabled = enable

    @command('OUTPut:PROTection:WDOG[:STATe]', query=True)
    def _(channels, args, now, client):
        return '1' if instrument.wdog_enabled else '0'

    @command('OUTPut:PROTection:WDOG:DELay')
    def _(channels, args, now, client):
        value = number(one(args), 1, 3600, 'watchdog delay', 'S')
        instrument.wdog_delay = int(round(value))

    @command('OUTPut:PROTection:WDOG:DELay', query=True)
    def _(channels, args, now, client):
        return str(instrument.wdog_delay)

    def measure(index: int):
        def handler(channels, args, now, client):
            no_args(args)
            return ','.join(nr3(c.output(now, instrument.load_resistance)[index])
                            for c in instrument.select_channels(channels))
        return handler

    command('MEASure[:SCALar]:VOLTage[:DC]', query=True)(measure(0))
    command('MEASure[:SCALar]:CURRent[:DC]', query=True)(measure(1))

    @command('STATus:OPERation:CONDition', query=True)
    def _(channels, args, now, client):
        replies = []
        for channel in instrument.select_channels(channels):
            volts, amps, limited = channel.output(now, instrument.load_resistance)
            bits = OPER_CC if limited else OPER_CV
            if not channel.output_on or channel.protection_latched:
                bits = OPER_OFF
            if channel.transient == 'initiated':
                bits |= OPER_WTG_TRAN
            if channel.transient == 'running':
                bits |= OPER_TRAN_ACTIVE
            replies.append(str(bits))
        return ','.join(replies)

    @command('STATus:QUEStionable[:EVENt]:CONDition', query=True)
    def _(channels, args, now, client):
        return ','.join(str(QUES_PROTECTION if c.protection_latched else 0)
                        for c in instrument.select_channels(channels))

    @command('EMULator:STATe', query=True)
    def _(channels, args, now, client):
        (channel,) = instrument.select_channels(channels or [1])
        volts, amps, limited = channel.output(now, instrument.load_resistance)
        return json.dumps({
            'time': time.time(), 'channel': channel.number,
            'output': channel.output_on, 'protection_latched': channel.protection_latched,
            'protection': channel.protection, 'ovp_level': channel.ovp_level,
            'live': channel.effective_on(),
            'output_events': list(instrument.output_events[channel.number]),
            'fault_mode': instrument.fault_mode, 'fault_started_at': instrument.fault_started_at,
            'output_voltage': volts, 'output_current': amps, 'current_limited': limited,
            'fixed_voltage': channel.voltage, 'current_limit': channel.current_limit,
            'volt_mode': channel.volt_mode, 'list_volt': channel.list_volt,
            'list_dwel': channel.list_dwel,
            'list_count': 'INF' if channel.list_count >= INFINITE_COUNT else int(channel.list_count),
            'trigger_source': channel.trigger_source, 'transient': channel.transient,
            'running': channel.transient == 'running',
            'list_position': channel.list_position(now),
            'triggered_at': channel.triggered_at, 'trigger_count': channel.trigger_count,
            'triggered_by_command': channel.triggered_by_command,
            'channel_log': list(instrument.channel_logs[channel.number]),
            'completed_count': channel.completed_count,
            'wdog_enabled': instrument.wdog_enabled, 'wdog_delay': instrument.wdog_delay,
            'wdog_tripped_at': instrument.wdog_tripped_at,
            'setting_commands': instrument.setting_commands, 'log': list(instrument.setting_log),
            'errors': list(instrument.error_history), 'queued_errors': len(instrument.errors),
            'connections': instrument.server.connection_count() if instrument.server else 0,
        })

    @command('EMULator:DELay')
    def _(channels, args, now, client):
        instrument.reply_delay = number(one(args), 0.0, 60.0, 'reply delay', 'S')

    @command('EMULator:DISConnect')
    def _(channels, args, now, client):
        if instrument.server:
            instrument.server.disconnect_instrument_clients()

    @command('EMULator:FAULt')
    def _(channels, args, now, client):
        if not args:
            raise ScpiError(-109, 'fault mode')
        mode = args[0].upper()
        if mode not in FAULT_MODES:
            raise ScpiError(-224, f'fault mode {mode} (one of {", ".join(FAULT_MODES)})')
        seconds = number(args[1], 0.0, 3600.0, 'fault duration', 'S') if len(args) > 1 else None
        delay = number(args[2], 0.0, 60.0, 'reply delay', 'S') if len(args) > 2 else 2.0
        instrument.set_fault(mode, seconds, delay)

    @command('EMULator:ERRor')
    def _(channels, args, now, client):
        if args and args[0].upper() == 'NONE':
            instrument.injected_errors = []
            return
        if len(args) != 2:
            raise ScpiError(-109, 'EMUL:ERROR <header>,<code> or NONE')
        try:
            code = int(args[1])
        except ValueError:
            raise ScpiError(-104, f'error code {args[1]!r}') from None
        if code not in ERROR_TEXT:
            raise ScpiError(-224, f'error code {code}')
        instrument.injected_errors.append((compile_pattern(args[0]), code, args[0]))

    return entries
