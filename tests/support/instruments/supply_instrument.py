"""The emulated mainframe: channels, error queue, I/O watchdog, injected faults, and the dispatch of
received lines to the command table (supply_commands)."""
from __future__ import annotations

import collections
import re
import threading
import time
from typing import TYPE_CHECKING

from support.instruments.scpi_syntax import ERROR_TEXT, ScpiError, matches, split_params
from support.instruments.supply_channel import Channel
from support.instruments.supply_commands import command_table

if TYPE_CHECKING:
    from support.instruments.supply_server import EmulatorServer

ERROR_QUEUE_LENGTH = 20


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
        self.server: EmulatorServer | None = None
        self.table = command_table(self)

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
            if matches(nodes, parts):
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
            if query == is_query and matches(pattern_nodes, parts):
                channels, args = split_params(params)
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

    def select_channels(self, channels: list[int] | None) -> list[Channel]:
        """The channels of a channel list (@n,...); -109 without one, -222 for one that does not exist."""
        if channels is None:
            raise ScpiError(-109, 'channel list (@n)')
        result = []
        for number in channels:
            if not 1 <= number <= len(self.channels):
                raise ScpiError(-222, f'channel {number}')
            result.append(self.channels[number - 1])
        return result
