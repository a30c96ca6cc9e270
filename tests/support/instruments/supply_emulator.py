"""A Keysight N6700-family supply emulator speaking SCPI over TCP (test instrument only).

Run as its own process:

    python tests/support/supply_emulator.py --port 0 [--channels 1] [--voltage-rating 20]

The first stdout line is `LISTENING <host> <port> <control port>`; nothing
else goes to stdout. Tests use `SupplyEmulator` below, which starts it, learns
the ports and talks to the control port.

Two ports:
- the instrument port is what the driver connects to; it is subject to the
  injected faults below, and what arrives there is the instrument's SCPI I/O
  (it feeds the I/O watchdog, setting commands are logged);
- the control port is the test's back door: the same commands, never faulted,
  never counted as I/O, not logged.

What it enforces, as the instrument does (error numbers of IEEE 488.2/SCPI):
- headers in short or long form, optional nodes, `;`-separated commands;
  unknown header -113, bad syntax -102, wrong data type -104, missing
  parameter -109, bad enumeration -224;
- ranges: VOLT/LIST:VOLT 0..102 % of the voltage rating, CURR 0..102 % of
  the current rating, VOLT:PROT 0..120 % of the rating, LIST:DWEL
  0..262.144 s (rounded to 1 us below 0.262144 s, 10/100/1000 us per decade
  above), LIST:COUN 1..4096|INF, a channel that does not exist: -222; lists
  longer than 512 steps: -223;
- the list state machine: INIT:TRAN needs VOLT:MODE LIST and list lengths
  that agree (equal or 1), else -221; INIT while initiated -213; *TRG with
  nothing initiated -211; changing list data or VOLT:MODE while the list is
  initiated or running -221 (emulator rule: the driver must ABOR first);
  `*TRG` triggers every channel initiated with TRIG:TRAN:SOUR BUS,
  `TRIG:TRAN (@n)` the listed channels only (whatever their source; -211 for
  a listed channel not initiated);
  ABOR:TRAN returns the output to the fixed VOLT level; the list runs in real
  time and completes after LIST:COUN repetitions (LIST:TERM:LAST OFF);
- protections that latch the output off (OUTP? unchanged) until
  OUTP:PROT:CLE: the I/O watchdog (OUTP:PROT:WDOG, :DEL 1..3600 s) after no
  SCPI I/O on the instrument port for the delay, and over-voltage (VOLT:PROT)
  when the programmed output (fixed level or any list step) exceeds it;
- the error queue (20 entries, -350 on overflow), *CLS, *RST;
- a resistive load (--load-resistance) and constant-current limiting for
  MEAS:VOLT?/MEAS:CURR? and the CV/CC bits of STAT:OPER:COND?.

Test hooks (vendor commands; on the instrument port they do not count as I/O):
- `EMUL:STATE? (@n)` one line of JSON: the channel state, the setting-command
  log (`log`: all channels), the channel's own log (`channel_log`: [wall time,
  command] of every setting command that names the channel or no channel),
  `triggered_by_command` (triggers of the channel by a command naming it),
  every error ever queued, and `output_events` (wall time, on/off, cause) of
  every change of the channel's effective output;
- several instrument-port connections at once (as the N6700's socket
  sessions): each line of one connection executes whole, and any
  connection's I/O feeds the one (global) I/O watchdog;
- `EMUL:DELAY <s>` delays the replies to all other queries;
- `EMUL:DISCONNECT` closes every instrument-port connection (peer gone);
- `EMUL:FAULT <mode>[,<seconds>[,<reply delay s>]]` injects a fault on the
  instrument port, for the given time (then the link returns by itself) or
  until `EMUL:FAULT NONE`: DROP (every connection is closed, new ones too),
  REFUSE (connections refused: nothing listens), HANG (nothing is executed
  or answered, no I/O: the watchdog runs on), MUTE (commands executed, no
  reply), GARBAGE (commands executed, every reply is noise), SLOW (replies
  after the reply delay, default 2 s);
- `EMUL:ERROR <header>,<code>` makes every command with that header (e.g.
  `LIST:VOLT,-222`) fail with that error instead of executing;
  `EMUL:ERROR NONE` clears it.
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import pathlib
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time

ERROR_TEXT = {
    -100: 'Command error', -102: 'Syntax error', -104: 'Data type error',
    -108: 'Parameter not allowed', -109: 'Missing parameter', -113: 'Undefined header',
    -211: 'Trigger ignored', -213: 'Init ignored', -221: 'Settings conflict',
    -222: 'Data out of range', -223: 'Too much data', -224: 'Illegal parameter value',
    -350: 'Queue overflow',
}
FAULT_MODES = ('NONE', 'DROP', 'REFUSE', 'HANG', 'MUTE', 'GARBAGE', 'SLOW')
GARBAGE_REPLY = '#\x15GARBAGE~~%%'
MAX_LIST_STEPS = 512
MAX_DWELL_S = 262.144
MAX_LIST_COUNT = 4096
INFINITE_COUNT = 9.9e37
ERROR_QUEUE_LENGTH = 20
# STATus:OPERation condition bits (N6700).
OPER_CV, OPER_CC, OPER_OFF, OPER_WTG_TRAN, OPER_TRAN_ACTIVE = 1, 2, 4, 16, 64
# STATus:QUEStionable condition bit for a latched protection (emulator choice).
QUES_PROTECTION = 1 << 11


class ScpiError(Exception):
    def __init__(self, code: int, detail: str = ''):
        super().__init__(code, detail)
        self.code = code
        self.detail = detail


def _mnemonic_forms(long_form: str) -> tuple[str, str]:
    short = ''.join(ch for ch in long_form if ch.isupper() or ch.isdigit() or ch == '*')
    return short, long_form.upper()


def _compile_pattern(pattern: str) -> list[tuple[tuple[str, str], bool]]:
    """'[SOURce:]LIST:DWELl' -> [((SOUR, SOURCE), optional), ((LIST, LIST), False), ...]."""
    nodes = []
    for optional_name, name in re.findall(r'\[:?([A-Za-z*]+):?\]|([A-Za-z*]+)', pattern):
        nodes.append((_mnemonic_forms(optional_name or name), bool(optional_name)))
    return nodes


def _match(nodes, parts, i=0, j=0) -> bool:
    if i == len(nodes):
        return j == len(parts)
    (short, long), optional = nodes[i]
    if j < len(parts) and parts[j] in (short, long):
        if _match(nodes, parts, i + 1, j + 1):
            return True
    return optional and _match(nodes, parts, i + 1, j)


class Channel:
    """One output channel: fixed settings, list, transient system, output."""

    def __init__(self, number: int, voltage_rating: float, current_rating: float):
        self.number = number
        self.voltage_max = 1.02 * voltage_rating
        self.current_max = 1.02 * current_rating
        self.ovp_max = 1.2 * voltage_rating
        self.reset()

    def reset(self) -> None:
        self.output_on = False
        self.protection_latched = False
        self.protection = ''  # what latched the output off: 'watchdog' or 'over-voltage'
        self.ovp_level = self.ovp_max
        self.voltage = 0.0
        self.current_limit = min(1.0, self.current_max)
        self.volt_mode = 'FIX'
        self.list_volt = [0.0]
        self.list_dwel = [0.001]
        self.list_count: float = 1
        self.list_step = 'AUTO'
        self.list_term_last = False
        self.trigger_source = 'BUS'
        self.transient = 'idle'
        self.trigger_monotonic_ns = 0
        self.triggered_at: float | None = None
        self.trigger_count = 0
        self.triggered_by_command = 0  # by TRIG:TRAN naming this channel
        self.completed_count = 0

    def list_period_ns(self) -> int:
        steps = max(len(self.list_volt), len(self.list_dwel))
        dwel = self.list_dwel if len(self.list_dwel) == steps else self.list_dwel * steps
        return sum(round(d * 1e9) for d in dwel)

    def update(self, now_ns: int) -> None:
        """Complete a finite list whose time is over."""
        if self.transient != 'running' or self.list_count >= INFINITE_COUNT:
            return
        total = self.list_period_ns() * int(self.list_count)
        if now_ns - self.trigger_monotonic_ns >= total:
            self.transient = 'idle'
            self.completed_count += 1

    def list_position(self, now_ns: int) -> int:
        """Index of the list step being output (-1 when no list runs)."""
        if self.transient != 'running':
            return -1
        steps = max(len(self.list_volt), len(self.list_dwel))
        dwel = self.list_dwel if len(self.list_dwel) == steps else self.list_dwel * steps
        period = self.list_period_ns()
        if period <= 0:
            return steps - 1
        phase = (now_ns - self.trigger_monotonic_ns) % period
        elapsed = 0
        for index, dwell in enumerate(dwel):
            elapsed += round(dwell * 1e9)
            if phase < elapsed:
                return index
        return steps - 1

    def programmed_voltage(self, now_ns: int) -> float:
        index = self.list_position(now_ns)
        if index < 0:
            return self.voltage
        return self.list_volt[index] if len(self.list_volt) > 1 else self.list_volt[0]

    def effective_on(self) -> bool:
        """True while the terminals are live (relay on, no protection latched)."""
        return self.output_on and not self.protection_latched

    def over_voltage(self, now_ns: int) -> bool:
        """The programmed output (fixed level, or any step of a running list) exceeds VOLT:PROT."""
        if not self.effective_on():
            return False
        if self.transient == 'running' and max(self.list_volt) > self.ovp_level:
            return True
        return self.programmed_voltage(now_ns) > self.ovp_level

    def output(self, now_ns: int, load_resistance: float) -> tuple[float, float, bool]:
        """(volts, amperes, current limited) at the terminals."""
        if not self.output_on or self.protection_latched:
            return 0.0, 0.0, False
        volts = self.programmed_voltage(now_ns)
        amps = volts / load_resistance
        if amps > self.current_limit:
            return self.current_limit * load_resistance, self.current_limit, True
        return volts, amps, False


class Instrument:
    """The mainframe: channels, error queue, watchdog, the command table."""

    def __init__(self, channels: int, voltage_rating: float, current_rating: float,
                 load_resistance: float, model: str):
        self.channels = [Channel(n + 1, voltage_rating, current_rating) for n in range(channels)]
        self.load_resistance = load_resistance
        self.model = model
        self.lock = threading.RLock()
        self.errors: collections.deque = collections.deque()
        self.error_history: collections.deque = collections.deque(maxlen=200)
        self.setting_log: collections.deque = collections.deque(maxlen=200)
        self.channel_logs: dict[int, collections.deque] = {
            c.number: collections.deque(maxlen=2000) for c in self.channels}
        self.setting_commands = 0
        self.reply_delay = 0.0
        self.fault_mode = 'NONE'
        self.fault_started_at: float | None = None  # wall time the current fault began
        self.fault_until_ns: int | None = None
        self.fault_reply_delay = 2.0
        self.injected_errors: list[tuple[list, int, str]] = []
        self.output_events: dict[int, collections.deque] = {
            c.number: collections.deque(maxlen=500) for c in self.channels}
        self._effective = {c.number: False for c in self.channels}
        self.wdog_enabled = False
        self.wdog_delay = 60
        self.last_io_ns = time.monotonic_ns()
        self.wdog_tripped_at: float | None = None
        self.server: 'EmulatorServer | None' = None
        self.table = self._build_table()

    # -- error queue ---------------------------------------------------
    def push_error(self, code: int, detail: str = '') -> None:
        text = ERROR_TEXT.get(code, 'Error') + (f'; {detail}' if detail else '')
        self.error_history.append([code, text])
        if len(self.errors) >= ERROR_QUEUE_LENGTH:
            self.errors[-1] = (-350, ERROR_TEXT[-350])
            return
        self.errors.append((code, text))

    # -- time ----------------------------------------------------------
    def update(self, now_ns: int) -> None:
        """Advance lists, watchdog, protections, fault expiry; record output changes."""
        if self.fault_until_ns is not None and now_ns >= self.fault_until_ns:
            self.set_fault('NONE')
        if (self.wdog_enabled and self.wdog_tripped_at is None
                and now_ns - self.last_io_ns > self.wdog_delay * 1_000_000_000):
            trip_ns = self.last_io_ns + self.wdog_delay * 1_000_000_000
            self.wdog_tripped_at = time.time() - (now_ns - trip_ns) / 1e9
            for channel in self.channels:
                if not channel.protection_latched:
                    channel.protection_latched, channel.protection = True, 'watchdog'
            self.record_outputs(self.wdog_tripped_at, 'watchdog')
        for channel in self.channels:
            channel.update(now_ns)
            if channel.over_voltage(now_ns):
                channel.protection_latched, channel.protection = True, 'over-voltage'
        self.record_outputs(time.time(), 'update')

    def record_outputs(self, wall_time: float, cause: str) -> None:
        """Append an output event for every channel whose effective output changed."""
        for channel in self.channels:
            on = channel.effective_on()
            if on != self._effective[channel.number]:
                self._effective[channel.number] = on
                label = cause if on or not channel.protection_latched else channel.protection
                self.output_events[channel.number].append([wall_time, on, label])

    # -- faults --------------------------------------------------------
    def set_fault(self, mode: str, seconds: float | None = None, reply_delay: float = 2.0) -> None:
        """Inject (or with 'NONE' end) a fault on the instrument port."""
        self.fault_mode = mode
        self.fault_started_at = None if mode == 'NONE' else time.time()
        self.fault_reply_delay = reply_delay
        self.fault_until_ns = (None if mode == 'NONE' or seconds is None
                               else time.monotonic_ns() + round(seconds * 1e9))
        if self.server is not None:
            self.server.fault_changed(mode)

    def injected_error(self, segment: str) -> int:
        """The error code injected for this command (0 when none)."""
        match = re.match(r'^:?([A-Za-z*][A-Za-z0-9:*]*\??)', segment)
        if match is None:
            return 0
        parts = match.group(1).rstrip('?').upper().split(':')
        for nodes, code, _ in self.injected_errors:
            if _match(nodes, parts):
                return code
        return 0

    # -- dispatch ------------------------------------------------------
    def handle(self, message: str, client, control: bool = False) -> list[str]:
        """Execute one received line; the replies to its queries.

        `control`: from the control port (no I/O for the watchdog, not logged,
        no injected errors).
        """
        replies: list[str] = []
        segments = [s.strip() for s in message.split(';') if s.strip()]
        vendor = bool(segments) and all(s.upper().lstrip(':').startswith('EMUL') for s in segments)
        with self.lock:
            now_ns = time.monotonic_ns()
            self.update(now_ns)
            if not vendor and not control:
                self.last_io_ns = now_ns
            for segment in segments:
                try:
                    code = 0 if control else self.injected_error(segment)
                    if code:
                        raise ScpiError(code, f'injected on {segment[:40]}')
                    reply = self._execute(segment, now_ns, client, log=not control)
                except ScpiError as error:
                    self.push_error(error.code, error.detail)
                    continue
                if reply is not None:
                    replies.append(reply)
            for channel in self.channels:
                if channel.over_voltage(now_ns):
                    channel.protection_latched, channel.protection = True, 'over-voltage'
            self.record_outputs(time.time(), 'command')
        return replies

    def _execute(self, segment: str, now_ns: int, client, log: bool = True) -> str | None:
        match = re.match(r'^:?([A-Za-z*][A-Za-z0-9:*]*\??)(?:\s+(.*))?$', segment, re.S)
        if match is None:
            raise ScpiError(-102, segment[:40])
        header, params = match.group(1), (match.group(2) or '').strip()
        is_query = header.endswith('?')
        parts = header.rstrip('?').upper().split(':')
        for pattern_nodes, query, handler in self.table:
            if query == is_query and _match(pattern_nodes, parts):
                channels, args = self._split_params(params)
                result = handler(channels, args, now_ns, client)
                if log and not is_query and not header.upper().startswith('EMUL'):
                    self.setting_commands += 1
                    self.setting_log.append(segment.lstrip(':'))
                    entry = [time.time(), segment.lstrip(':')]
                    for number in (channels if channels is not None else self.channel_logs):
                        if number in self.channel_logs:
                            self.channel_logs[number].append(entry)
                return result
        raise ScpiError(-113, header)

    def _split_params(self, params: str) -> tuple[list[int] | None, list[str]]:
        channels = None
        found = re.search(r'\(@([^)]*)\)', params)
        if found:
            channels = []
            for item in found.group(1).split(','):
                item = item.strip()
                try:
                    if ':' in item:
                        first, last = (int(x) for x in item.split(':'))
                        channels.extend(range(first, last + 1))
                    else:
                        channels.append(int(item))
                except ValueError:
                    raise ScpiError(-102, f'channel list {found.group(0)}') from None
            params = params[:found.start()] + params[found.end():]
        args = [a.strip() for a in params.split(',')]
        args = [a for a in args if a]
        return channels, args

    # -- helpers -------------------------------------------------------
    def _channels(self, channels: list[int] | None) -> list[Channel]:
        if channels is None:
            raise ScpiError(-109, 'channel list (@n)')
        result = []
        for number in channels:
            if not 1 <= number <= len(self.channels):
                raise ScpiError(-222, f'channel {number}')
            result.append(self.channels[number - 1])
        return result

    @staticmethod
    def _no_args(args: list[str]) -> None:
        if args:
            raise ScpiError(-108, ','.join(args))

    @staticmethod
    def _number(text: str, low: float, high: float, what: str, units: str = '') -> float:
        upper = text.upper()
        if upper in ('MIN', 'MINIMUM'):
            return low
        if upper in ('MAX', 'MAXIMUM'):
            return high
        match = re.match(r'^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)$', text)
        if match is None:
            raise ScpiError(-104, f'{what} {text!r}')
        value = float(match.group(1))
        suffix = match.group(2).upper()
        scale = {'': 1.0, units: 1.0, 'M' + units: 1e-3, 'U' + units: 1e-6}
        if suffix not in scale:
            raise ScpiError(-104, f'{what} suffix {suffix!r}')
        value *= scale[suffix]
        if not (math.isfinite(value) and low <= value <= high):
            raise ScpiError(-222, f'{what} {value:g} outside {low:g}..{high:g}')
        return value

    @staticmethod
    def _bool(text: str) -> bool:
        upper = text.upper()
        if upper in ('1', 'ON'):
            return True
        if upper in ('0', 'OFF'):
            return False
        raise ScpiError(-224, text)

    @staticmethod
    def _one(args: list[str]) -> str:
        if not args:
            raise ScpiError(-109)
        if len(args) > 1:
            raise ScpiError(-108, ','.join(args[1:]))
        return args[0]

    @staticmethod
    def _idle(channel: Channel, what: str) -> None:
        if channel.transient != 'idle':
            raise ScpiError(-221, f'{what} while the list is {channel.transient} (ABOR:TRAN first)')

    @staticmethod
    def _nr3(value: float) -> str:
        return f'{value:+.8E}'

    @staticmethod
    def _rounded_dwell(value: float) -> float:
        resolution, limit = 1e-6, 0.262144
        while value > limit * (1 + 1e-12) and resolution < 1e-3:
            resolution *= 10
            limit *= 10
        return round(round(value / resolution) * resolution, 9)

    # -- command table ---------------------------------------------------
    def _build_table(self):
        entries = []

        def command(pattern: str, query: bool = False):
            def register(handler):
                entries.append((_compile_pattern(pattern), query, handler))
                return handler
            return register

        @command('*IDN', query=True)
        def _(channels, args, now, client):
            return f'Keysight Technologies,{self.model},MY00000042,EMULATOR.1'

        @command('*RST')
        def _(channels, args, now, client):
            for channel in self.channels:
                channel.reset()
            self.wdog_enabled, self.wdog_delay, self.wdog_tripped_at = False, 60, None

        @command('*CLS')
        def _(channels, args, now, client):
            self.errors.clear()

        @command('*OPC', query=True)
        def _(channels, args, now, client):
            return '1'

        @command('*TRG')
        def _(channels, args, now, client):
            armed = [c for c in self.channels if c.transient == 'initiated'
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
            self._no_args(args)
            selected = self._channels(channels)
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
            if not self.errors:
                return '+0,"No error"'
            code, text = self.errors.popleft()
            return f'{code:+d},"{text}"'

        def level(attribute: str, maximum: str, units: str, what: str):
            def setter(channels, args, now, client):
                for channel in self._channels(channels):
                    value = self._number(self._one(args), 0.0, getattr(channel, maximum), what, units)
                    setattr(channel, attribute, value)

            def getter(channels, args, now, client):
                replies = []
                for channel in self._channels(channels):
                    choice = args[0].upper() if args else ''
                    if choice in ('MAX', 'MAXIMUM'):
                        replies.append(self._nr3(getattr(channel, maximum)))
                    elif choice in ('MIN', 'MINIMUM'):
                        replies.append(self._nr3(0.0))
                    elif choice:
                        raise ScpiError(-224, choice)
                    else:
                        replies.append(self._nr3(getattr(channel, attribute)))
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
            for channel in self._channels(channels):
                channel.ovp_level = self._number(self._one(args), 0.0, channel.ovp_max,
                                                 'over-voltage protection', 'V')

        @command(ovp_pattern, query=True)
        def _(channels, args, now, client):
            replies = []
            for channel in self._channels(channels):
                choice = args[0].upper() if args else ''
                if choice in ('MAX', 'MAXIMUM'):
                    replies.append(self._nr3(channel.ovp_max))
                elif choice in ('MIN', 'MINIMUM'):
                    replies.append(self._nr3(0.0))
                elif choice:
                    raise ScpiError(-224, choice)
                else:
                    replies.append(self._nr3(channel.ovp_level))
            return ','.join(replies)

        @command('[SOURce:]VOLTage:MODE')
        def _(channels, args, now, client):
            choice = self._one(args).upper()
            modes = {'FIX': 'FIX', 'FIXED': 'FIX', 'LIST': 'LIST'}
            if choice not in modes:
                raise ScpiError(-224, f'VOLT:MODE {choice} (emulated: FIXed|LIST)')
            for channel in self._channels(channels):
                self._idle(channel, 'VOLT:MODE')
                channel.volt_mode = modes[choice]

        @command('[SOURce:]VOLTage:MODE', query=True)
        def _(channels, args, now, client):
            return ','.join(c.volt_mode for c in self._channels(channels))

        @command('[SOURce:]LIST:VOLTage[:LEVel]')
        def _(channels, args, now, client):
            if not args:
                raise ScpiError(-109, 'LIST:VOLT values')
            if len(args) > MAX_LIST_STEPS:
                raise ScpiError(-223, f'{len(args)} list steps > {MAX_LIST_STEPS}')
            for channel in self._channels(channels):
                values = [self._number(a, 0.0, channel.voltage_max, 'list voltage', 'V') for a in args]
                self._idle(channel, 'LIST:VOLT')
                channel.list_volt = values

        @command('[SOURce:]LIST:VOLTage[:LEVel]', query=True)
        def _(channels, args, now, client):
            (channel,) = self._channels(channels)
            return ','.join(self._nr3(v) for v in channel.list_volt)

        @command('[SOURce:]LIST:VOLTage:POINts', query=True)
        def _(channels, args, now, client):
            return ','.join(str(len(c.list_volt)) for c in self._channels(channels))

        @command('[SOURce:]LIST:DWELl')
        def _(channels, args, now, client):
            if not args:
                raise ScpiError(-109, 'LIST:DWEL values')
            if len(args) > MAX_LIST_STEPS:
                raise ScpiError(-223, f'{len(args)} list steps > {MAX_LIST_STEPS}')
            values = [self._rounded_dwell(self._number(a, 0.0, MAX_DWELL_S, 'dwell', 'S'))
                      for a in args]
            for channel in self._channels(channels):
                self._idle(channel, 'LIST:DWEL')
                channel.list_dwel = values

        @command('[SOURce:]LIST:DWELl', query=True)
        def _(channels, args, now, client):
            (channel,) = self._channels(channels)
            return ','.join(self._nr3(v) for v in channel.list_dwel)

        @command('[SOURce:]LIST:DWELl:POINts', query=True)
        def _(channels, args, now, client):
            return ','.join(str(len(c.list_dwel)) for c in self._channels(channels))

        @command('[SOURce:]LIST:COUNt')
        def _(channels, args, now, client):
            text = self._one(args)
            if text.upper() in ('INF', 'INFINITY'):
                count = INFINITE_COUNT
            else:
                count = self._number(text, 1, MAX_LIST_COUNT, 'list count')
                if count != int(count):
                    raise ScpiError(-222, f'list count {count:g} not a whole number')
            for channel in self._channels(channels):
                self._idle(channel, 'LIST:COUN')
                channel.list_count = count

        @command('[SOURce:]LIST:COUNt', query=True)
        def _(channels, args, now, client):
            return ','.join('9.9E+37' if c.list_count >= INFINITE_COUNT else str(int(c.list_count))
                            for c in self._channels(channels))

        @command('[SOURce:]LIST:STEP')
        def _(channels, args, now, client):
            choice = self._one(args).upper()
            if choice not in ('AUTO', 'ONCE'):
                raise ScpiError(-224, choice)
            if choice == 'ONCE':
                raise ScpiError(-221, 'LIST:STEP ONCE is not emulated')
            for channel in self._channels(channels):
                self._idle(channel, 'LIST:STEP')
                channel.list_step = choice

        @command('[SOURce:]LIST:TERMinate:LAST')
        def _(channels, args, now, client):
            value = self._bool(self._one(args))
            if value:
                raise ScpiError(-221, 'LIST:TERM:LAST ON is not emulated')
            for channel in self._channels(channels):
                channel.list_term_last = value

        @command('TRIGger:TRANsient:SOURce')
        def _(channels, args, now, client):
            choice = self._one(args).upper()
            sources = {'BUS': 'BUS', 'IMM': 'IMM', 'IMMEDIATE': 'IMM', 'EXT': 'EXT',
                       'EXTERNAL': 'EXT'}
            if choice not in sources:
                raise ScpiError(-224, choice)
            for channel in self._channels(channels):
                channel.trigger_source = sources[choice]

        @command('TRIGger:TRANsient:SOURce', query=True)
        def _(channels, args, now, client):
            return ','.join(c.trigger_source for c in self._channels(channels))

        @command('INITiate[:IMMediate]:TRANsient')
        def _(channels, args, now, client):
            self._no_args(args)
            for channel in self._channels(channels):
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
            self._no_args(args)
            for channel in self._channels(channels):
                channel.transient = 'idle'

        @command('OUTPut[:STATe]')
        def _(channels, args, now, client):
            value = self._bool(self._one(args))
            for channel in self._channels(channels):
                channel.output_on = value

        @command('OUTPut[:STATe]', query=True)
        def _(channels, args, now, client):
            return ','.join('1' if c.output_on else '0' for c in self._channels(channels))

        @command('OUTPut:PROTection:CLEar')
        def _(channels, args, now, client):
            for channel in self._channels(channels):
                channel.protection_latched, channel.protection = False, ''
            if not any(c.protection_latched for c in self.channels):
                self.wdog_tripped_at = None

        @command('OUTPut:PROTection:WDOG[:STATe]')
        def _(channels, args, now, client):
            enable = self._bool(self._one(args))
            if enable and not self.wdog_enabled:
                self.last_io_ns = now  # arming starts the delay afresh
            self.wdog_enabled = enable

        @command('OUTPut:PROTection:WDOG[:STATe]', query=True)
        def _(channels, args, now, client):
            return '1' if self.wdog_enabled else '0'

        @command('OUTPut:PROTection:WDOG:DELay')
        def _(channels, args, now, client):
            value = self._number(self._one(args), 1, 3600, 'watchdog delay', 'S')
            self.wdog_delay = int(round(value))

        @command('OUTPut:PROTection:WDOG:DELay', query=True)
        def _(channels, args, now, client):
            return str(self.wdog_delay)

        def measure(index: int):
            def handler(channels, args, now, client):
                self._no_args(args)
                return ','.join(self._nr3(c.output(now, self.load_resistance)[index])
                                for c in self._channels(channels))
            return handler

        command('MEASure[:SCALar]:VOLTage[:DC]', query=True)(measure(0))
        command('MEASure[:SCALar]:CURRent[:DC]', query=True)(measure(1))

        @command('STATus:OPERation:CONDition', query=True)
        def _(channels, args, now, client):
            replies = []
            for channel in self._channels(channels):
                volts, amps, limited = channel.output(now, self.load_resistance)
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
                            for c in self._channels(channels))

        @command('EMULator:STATe', query=True)
        def _(channels, args, now, client):
            (channel,) = self._channels(channels or [1])
            volts, amps, limited = channel.output(now, self.load_resistance)
            return json.dumps({
                'time': time.time(), 'channel': channel.number,
                'output': channel.output_on, 'protection_latched': channel.protection_latched,
                'protection': channel.protection, 'ovp_level': channel.ovp_level,
                'live': channel.effective_on(),
                'output_events': list(self.output_events[channel.number]),
                'fault_mode': self.fault_mode, 'fault_started_at': self.fault_started_at,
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
                'channel_log': list(self.channel_logs[channel.number]),
                'completed_count': channel.completed_count,
                'wdog_enabled': self.wdog_enabled, 'wdog_delay': self.wdog_delay,
                'wdog_tripped_at': self.wdog_tripped_at,
                'setting_commands': self.setting_commands, 'log': list(self.setting_log),
                'errors': list(self.error_history), 'queued_errors': len(self.errors),
                'connections': self.server.connection_count() if self.server else 0,
            })

        @command('EMULator:DELay')
        def _(channels, args, now, client):
            self.reply_delay = self._number(self._one(args), 0.0, 60.0, 'reply delay', 'S')

        @command('EMULator:DISConnect')
        def _(channels, args, now, client):
            if self.server:
                self.server.disconnect_instrument_clients()

        @command('EMULator:FAULt')
        def _(channels, args, now, client):
            if not args:
                raise ScpiError(-109, 'fault mode')
            mode = args[0].upper()
            if mode not in FAULT_MODES:
                raise ScpiError(-224, f'fault mode {mode} (one of {", ".join(FAULT_MODES)})')
            seconds = self._number(args[1], 0.0, 3600.0, 'fault duration', 'S') if len(args) > 1 else None
            delay = self._number(args[2], 0.0, 60.0, 'reply delay', 'S') if len(args) > 2 else 2.0
            self.set_fault(mode, seconds, delay)

        @command('EMULator:ERRor')
        def _(channels, args, now, client):
            if args and args[0].upper() == 'NONE':
                self.injected_errors = []
                return
            if len(args) != 2:
                raise ScpiError(-109, 'EMUL:ERROR <header>,<code> or NONE')
            try:
                code = int(args[1])
            except ValueError:
                raise ScpiError(-104, f'error code {args[1]!r}') from None
            if code not in ERROR_TEXT:
                raise ScpiError(-224, f'error code {code}')
            self.injected_errors.append((_compile_pattern(args[0]), code, args[0]))

        return entries


class EmulatorServer:
    """The instrument port (faults apply) and the control port, with a 5 ms instrument tick.

    Each accept loop owns its listening socket: under REFUSE the instrument
    loop closes it (connections are refused by the kernel) and binds the same
    port again when the fault ends.
    """

    TICK_S = 0.005

    def __init__(self, host: str, port: int, control_port: int, instrument: Instrument):
        self.host = host
        self.instrument = instrument
        instrument.server = self
        self._lock = threading.Lock()
        self._clients: dict[socket.socket, bool] = {}  # socket -> is a control client
        self._stop = threading.Event()
        self._listener: socket.socket | None = self._listen(port)
        self.port = self._listener.getsockname()[1]
        self._control_listener = self._listen(control_port)
        self.control_port = self._control_listener.getsockname()[1]

    def _listen(self, port: int) -> socket.socket:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, port))
        listener.listen(16)
        listener.settimeout(0.02)
        return listener

    # -- accepting ---------------------------------------------------------
    def _accept_instrument(self) -> None:
        while not self._stop.is_set():
            refusing = self.instrument.fault_mode == 'REFUSE'
            if refusing and self._listener is not None:
                self._listener.close()
                self._listener = None
            elif not refusing and self._listener is None:
                try:
                    self._listener = self._listen(self.port)
                except OSError:
                    time.sleep(0.01)
                    continue
            if self._listener is None:
                time.sleep(0.01)
                continue
            try:
                sock, _ = self._listener.accept()
            except (socket.timeout, OSError):
                continue
            if self.instrument.fault_mode == 'DROP':
                sock.close()
                continue
            self._start_client(sock, control=False)

    def _accept_control(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._control_listener.accept()
            except (socket.timeout, OSError):
                continue
            self._start_client(sock, control=True)

    def _start_client(self, sock: socket.socket, control: bool) -> None:
        sock.settimeout(None)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._clients[sock] = control
        threading.Thread(target=self._serve, args=(sock, control), daemon=True).start()

    # -- one connection ----------------------------------------------------
    def _serve(self, sock: socket.socket, control: bool) -> None:
        buffer = b''
        try:
            while True:
                try:
                    chunk = sock.recv(65536)
                except OSError:
                    return
                if not chunk:
                    return
                buffer += chunk
                while b'\n' in buffer:
                    line, buffer = buffer.split(b'\n', 1)
                    text = line.decode('ascii', 'replace').strip()
                    if text and not self._answer(sock, text, control):
                        return
        finally:
            with self._lock:
                self._clients.pop(sock, None)
            sock.close()

    def _answer(self, sock: socket.socket, text: str, control: bool) -> bool:
        """Execute one line under the current fault; False when the connection is gone."""
        instrument = self.instrument
        vendor = text.upper().lstrip(':').startswith('EMUL')
        mode = 'NONE' if control or vendor else instrument.fault_mode
        if mode == 'HANG':
            return True  # the instrument's parser is frozen: nothing executed, nothing said
        replies = instrument.handle(text, sock, control=control)
        if not replies or mode == 'MUTE':
            return True
        if mode == 'GARBAGE':
            replies = [GARBAGE_REPLY]
        delay = 0.0 if control or vendor else instrument.reply_delay
        if mode == 'SLOW':
            delay = max(delay, instrument.fault_reply_delay)
        if delay:
            time.sleep(delay)
        try:
            sock.sendall((';'.join(replies) + '\n').encode('ascii', 'replace'))
        except OSError:
            return False
        return True

    # -- faults and bookkeeping --------------------------------------------
    def fault_changed(self, mode: str) -> None:
        """A fault began: DROP, REFUSE and HANG-free modes keep or cut the connections."""
        if mode in ('DROP', 'REFUSE'):
            self.disconnect_instrument_clients()

    def disconnect_instrument_clients(self) -> None:
        with self._lock:
            targets = [s for s, control in self._clients.items() if not control]
        for sock in targets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def connection_count(self) -> int:
        """Open connections on the instrument port."""
        with self._lock:
            return sum(1 for control in self._clients.values() if not control)

    def serve_forever(self) -> None:
        """Accept on both ports, tick the instrument until `close()` or KeyboardInterrupt."""
        for target in (self._accept_instrument, self._accept_control):
            threading.Thread(target=target, daemon=True).start()
        while not self._stop.is_set():
            time.sleep(self.TICK_S)
            with self.instrument.lock:
                self.instrument.update(time.monotonic_ns())

    def close(self) -> None:
        self._stop.set()
        for listener in (self._listener, self._control_listener):
            if listener is not None:
                listener.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--host', default='127.0.0.1')
    parser.add_argument('--port', type=int, default=0, help='instrument TCP port, 0 for a free one')
    parser.add_argument('--control-port', type=int, default=0, help='control TCP port, 0 for a free one')
    parser.add_argument('--channels', type=int, default=1)
    parser.add_argument('--voltage-rating', type=float, default=20.0, help='V (max programmable +2 %%)')
    parser.add_argument('--current-rating', type=float, default=5.0, help='A (max programmable +2 %%)')
    parser.add_argument('--load-resistance', type=float, default=8.0, help='ohm across each output')
    parser.add_argument('--model', default='N6700C')
    args = parser.parse_args(argv)
    instrument = Instrument(args.channels, args.voltage_rating, args.current_rating,
                            args.load_resistance, args.model)
    server = EmulatorServer(args.host, args.port, args.control_port, instrument)

    def terminate(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    print(f'LISTENING {args.host} {server.port} {server.control_port}', flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


class SupplyEmulator:
    """The emulator as a subprocess, for tests and benchmarks.

    `start()` launches it (port 0 = a free port the first time, the same
    instrument port again after `kill()`), `query`/`write` talk to its control
    port (never faulted, no I/O for the watchdog), `state()` returns the parsed
    `EMUL:STATE?`, `fault()` and `inject_error()` inject faults.
    """

    def __init__(self, log_dir: os.PathLike, port: int = 0, extra_args: tuple[str, ...] = ()):
        self.log_dir = pathlib.Path(log_dir)
        self.port = port
        self.control_port = 0
        self.extra_args = tuple(extra_args)
        self.process: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._buffer = b''
        self._starts = 0

    @property
    def resource(self) -> str:
        return f'TCPIP::127.0.0.1::{self.port}::SOCKET'

    def start(self, timeout: float = 10.0) -> 'SupplyEmulator':
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._starts += 1
        log = open(self.log_dir / f'supply_emulator_{self._starts}.log', 'wb')
        self.process = subprocess.Popen(
            [sys.executable, str(pathlib.Path(__file__).resolve()), '--port', str(self.port),
             *self.extra_args], stdout=subprocess.PIPE, stderr=log, start_new_session=True)
        log.close()
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        line = self.process.stdout.readline().decode() if ready else ''
        if not line.startswith('LISTENING'):
            self.kill()
            raise RuntimeError(f'supply emulator did not start (got {line!r})')
        self.port, self.control_port = int(line.split()[2]), int(line.split()[3])
        return self

    def __enter__(self) -> 'SupplyEmulator':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _connection(self) -> socket.socket:
        if self._sock is None:
            self._sock = socket.create_connection(('127.0.0.1', self.control_port), timeout=5.0)
            self._buffer = b''
        return self._sock

    def write(self, command: str) -> None:
        """Send a command and wait until the emulator has executed it."""
        self._connection().sendall(command.encode('ascii') + b'\n')
        self.state()

    def query(self, command: str) -> str:
        sock = self._connection()
        sock.sendall(command.encode('ascii') + b'\n')
        while b'\n' not in self._buffer:
            chunk = sock.recv(65536)
            if not chunk:
                self._drop_connection()
                raise ConnectionError('emulator closed the connection')
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b'\n', 1)
        return line.decode('ascii')

    def state(self, channel: int = 1) -> dict:
        return json.loads(self.query(f'EMUL:STATE? (@{channel})'))

    def fault(self, mode: str, seconds: float | None = None,
              reply_delay: float | None = None) -> float | None:
        """Inject a fault on the instrument port (see EMUL:FAULT); returns the wall-clock
        time the emulator began it (None for NONE)."""
        args = [mode] + ([f'{seconds:g}'] if seconds is not None else [])
        if reply_delay is not None:
            args += ([] if seconds is not None else ['3600']) + [f'{reply_delay:g}']
        self._connection().sendall(('EMUL:FAULT ' + ','.join(args)).encode('ascii') + b'\n')
        return self.state()['fault_started_at']

    def inject_error(self, header: str, code: int) -> None:
        """Every command with this header fails with `code` (see EMUL:ERROR)."""
        self.write(f'EMUL:ERROR {header},{code}')

    def reset(self) -> None:
        """*RST, empty error queue, no reply delay, no injected fault or error."""
        self.write('EMUL:FAULT NONE;EMUL:ERROR NONE;EMUL:DELAY 0')
        self.write('*RST;*CLS')

    def _drop_connection(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def kill(self) -> None:
        """SIGKILL, as if the instrument vanished; `start()` brings it back on the same port."""
        self._drop_connection()
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=5)
        if self.process is not None and self.process.stdout:
            self.process.stdout.close()

    def stop(self) -> None:
        self._drop_connection()
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        if self.process is not None and self.process.stdout:
            self.process.stdout.close()


if __name__ == '__main__':
    sys.exit(main())
