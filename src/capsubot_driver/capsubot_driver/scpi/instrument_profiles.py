"""Instrument profiles: how a programmable supply runs a PWM schedule (no rclpy).

A profile speaks one instrument family's SCPI through any object with
`write(command)` and `query(command) -> str` (normally `VisaTransport`). The
node and the backend only use the `SupplyProfile` interface, so another
model is added by writing one more subclass and registering it in
`PROFILES`; nothing else changes.

Protection on the instrument itself, programmed on every connection from the
driver's limits: the current limit (CURR = max_current), the over-voltage
protection (VOLT:PROT = max_voltage + ovp_margin: the output latches off if
anything programs more), and the instrument's own I/O watchdog
(OUTP:PROT:WDOG, delay 1..3600 s in whole seconds). The list itself runs
with LIST:COUN INF, so it never has to be renewed (no re-trigger glitches),
and the instrument disables the output when no SCPI I/O has arrived for the
delay. The driver keeps the link busy with read-backs several times per
delay, so while it lives the watchdog never trips; the worst-case time to
stop after the driver (or its host or network) dies is the delay,
`instrument_watchdog_delay` (default 1 s).

Several drivers on one instrument (`shared_instrument`, one channel each,
one VISA session each: the N6700 serves several socket sessions and
executes each message whole, so two drivers never interleave inside a
message): the list of each channel is triggered with `TRIG:TRAN (@n)`,
never the bare `*TRG` that starts every initiated channel; the I/O watchdog
is global to the mainframe and any session's I/O feeds it, so while one
driver lives it never trips for the other's channel. Each channel's
dead-man is then the list itself: LIST:COUN is finite (the list runs out
after about `instrument_watchdog_delay` and the output returns to the 0 V
fixed level) and the driver re-arms it on a period boundary while it lives;
its command watchdog still stops a lost commander. A driver on a shared
instrument never disarms the watchdog on close (another channel may still
rely on it for the case that all drivers die).

`emergency_off()` is what the driver sends on a fresh connection after a
link fault, and `capsubot up` when the driver died: the off commands as
writes (they reach an instrument that executes but no longer answers), then
one `OUTP?` to learn whether the output is known to be off.
"""
from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import dataclass

from ..schedule import PwmSchedule, run_lengths
from .transport import ConnectionFault

_ERROR_REPLY = re.compile(r'^\s*([+-]?\d+)\s*,\s*"(.*)"\s*$')


class InstrumentError(Exception):
    """The instrument reported errors (SYST:ERR?) or does not fit the configuration."""

    def __init__(self, message: str, errors: list[tuple[int, str]] | None = None):
        super().__init__(message)
        self.errors = list(errors or [])


def stale_reply(io, command: str, reply: str) -> ConnectionFault:
    """The fault for a reply that does not answer `command`; closes the session when it can."""
    reason = f'unexpected reply {reply!r} to {command} (stale reply after a timeout?)'
    fail = getattr(io, 'fail', None)
    return fail(reason) if fail else ConnectionFault(reason)


def drain_errors(io) -> list[tuple[int, str]]:
    """Read SYST:ERR? until "0, No error"; a reply of another shape is a ConnectionFault."""
    errors: list[tuple[int, str]] = []
    for _ in range(64):
        reply = io.query('SYST:ERR?')
        match = _ERROR_REPLY.match(reply)
        if match is None:
            raise stale_reply(io, 'SYST:ERR?', reply)
        code = int(match.group(1))
        if code == 0:
            return errors
        errors.append((code, match.group(2)))
    raise InstrumentError('SYST:ERR? never reported "No error" after 64 reads', errors)


@dataclass(frozen=True)
class SupplySetup:
    """What the profile programs on connect: channel, limits (V, A), the over-voltage
    protection above max_voltage (V), the I/O watchdog delay (s, 0 = not armed)."""

    channel: int
    max_voltage: float
    max_current: float
    watchdog_delay: float
    ovp_margin: float = 0.5
    shared_instrument: bool = False  # other drivers use other channels of this instrument

    @property
    def ovp_level(self) -> float:
        """V at which the instrument latches its output off (VOLT:PROT)."""
        return self.max_voltage + self.ovp_margin


@dataclass(frozen=True)
class Readback:
    """Measured volts and amperes, and the instrument's own view of its state."""

    voltage: float
    current: float
    current_limited: bool
    list_running: bool
    output_disabled: bool


class SupplyProfile(ABC):
    """Common interface of the instrument profiles."""

    name: str = ''
    max_list_steps: int = 0

    def __init__(self, io, channel: int = 1):
        if channel < 1:
            raise ValueError(f'channel must be >= 1, got {channel}')
        self.io = io
        self.channel = channel

    @abstractmethod
    def check_pwm(self, pwm: PwmSchedule) -> str:
        """Why the instrument cannot run `pwm` (list length, dwell range/resolution), '' if it can."""

    @abstractmethod
    def watchdog_problem(self, delay: float) -> str:
        """Why the instrument cannot arm its I/O watchdog with `delay` s, '' if it can (0: off)."""

    @abstractmethod
    def connect_safe(self, setup: SupplySetup) -> str:
        """Verify the link, force the output off, program limits and protection; return *IDN?."""

    @abstractmethod
    def set_limits(self, max_voltage: float, max_current: float, ovp_margin: float) -> None:
        """Program new (tighter) limits: current limit and over-voltage protection."""

    @abstractmethod
    def emergency_off(self) -> bool:
        """Best effort on a fresh session: off commands as plain writes, then True if
        the instrument confirms its output off (raises ConnectionFault on link errors)."""

    @abstractmethod
    def disarm_watchdog(self) -> None:
        """Disarm the I/O watchdog (after a confirmed off, on a clean close)."""

    @abstractmethod
    def load(self, pwm: PwmSchedule, output_on: bool, count: int | None = None) -> None:
        """Stop any running list and leave `pwm` armed at 0 V, waiting for `trigger()`;
        the output goes on only once the instrument accepted the list. `count`: periods
        before the list runs out and the output returns to 0 V (None: forever)."""

    @abstractmethod
    def trigger(self) -> None:
        """Start this channel's armed list now, no other channel's (and check the error
        queue right after)."""

    @abstractmethod
    def stop(self) -> None:
        """Output off: abort the list, 0 V, output relay off."""

    @abstractmethod
    def read_back(self) -> Readback:
        """Measured voltage and current and status bits."""

    def drain_errors(self) -> list[tuple[int, str]]:
        """Read SYST:ERR? until "0, No error" (see `drain_errors`)."""
        return drain_errors(self.io)

    def configure(self, what: str, commands: list[str]) -> None:
        """Send `commands` and SYST:ERR? as one compound message; raise on any queued error."""
        message = ''
        for command in commands:
            message += command if not message else (';' if command.startswith('*') else ';:') + command
        reply = self.io.query(message + ';:SYST:ERR?')
        match = _ERROR_REPLY.match(reply)
        if match is None:
            raise self._stale('SYST:ERR?', reply)
        if int(match.group(1)) != 0:
            errors = [(int(match.group(1)), match.group(2))] + self.drain_errors()
            listed = '; '.join(f'{code},"{text}"' for code, text in errors)
            raise InstrumentError(f'instrument error after {what}: {listed}', errors)

    def query_float(self, command: str) -> float:
        reply = self.io.query(command)
        try:
            return float(reply)
        except ValueError:
            raise self._stale(command, reply) from None

    def _stale(self, command: str, reply: str) -> ConnectionFault:
        return stale_reply(self.io, command, reply)


def _dwell_resolution_ns(dwell_ns: int) -> int:
    """N6700 LIST:DWEL resolution: 1 us below 0.262144 s, x10 per decade above, up to 262.144 s."""
    resolution = 1_000
    limit = 262_144_000
    while dwell_ns > limit and resolution < 1_000_000:
        resolution *= 10
        limit *= 10
    return resolution


class KeysightN6700(SupplyProfile):
    """Keysight N6700 family (N6700/N6705/N6702 mainframes) LIST mode, one channel.

    A PWM is a two-step list {U0, 0 V} with dwells {on-time, off-time},
    LIST:COUN INF (finite on a shared instrument), bus-triggered per channel
    (TRIG:TRAN:SOUR BUS, INIT:TRAN (@n), TRIG:TRAN (@n)). The
    fixed voltage is set to 0 V first, since ABOR:TRAN returns the output to
    the fixed setting. Channel-specific commands carry the channel list (@n).
    """

    name = 'keysight_n6700'
    max_list_steps = 512
    max_dwell_ns = 262_144_000_000
    max_list_count = 4096

    @property
    def chan(self) -> str:
        return f'(@{self.channel})'

    def check_pwm(self, pwm: PwmSchedule) -> str:
        runs = run_lengths(pwm.voltages())
        if len(runs) > self.max_list_steps:
            return f'schedule needs {len(runs)} list steps, {self.name} holds {self.max_list_steps}'
        for _, count in runs:
            dwell_ns = count * pwm.step_ns
            if dwell_ns > self.max_dwell_ns:
                return (f'dwell {dwell_ns / 1e9:g} s above the {self.name} maximum '
                        f'{self.max_dwell_ns / 1e9:g} s')
            resolution = _dwell_resolution_ns(dwell_ns)
            if dwell_ns % resolution:
                return (f'dwell {dwell_ns / 1e9:.9g} s not a multiple of the {self.name} '
                        f'resolution {resolution / 1e9:g} s at that length (step {pwm.step:g} s)')
        return ''

    def watchdog_problem(self, delay: float) -> str:
        if delay == 0:
            return ''
        if not (1.0 <= delay <= 3600.0 and float(delay).is_integer()):
            return (f'instrument_watchdog_delay {delay:g} s: the {self.name} I/O watchdog takes '
                    'whole seconds 1..3600')
        return ''

    def connect_safe(self, setup: SupplySetup) -> str:
        if setup.channel != self.channel:
            raise InstrumentError(f'setup channel {setup.channel} differs from profile channel '
                                  f'{self.channel}')
        problem = self.watchdog_problem(setup.watchdog_delay)
        if problem:
            raise InstrumentError(problem)
        identity = self.io.query('*IDN?')
        if not identity or ',' not in identity:
            raise self._stale('*IDN?', identity)
        self.configure('forcing the output off', ['*CLS', *self._output_off_commands()])
        rated_voltage = self.query_float(f'VOLT? MAX,{self.chan}')
        rated_current = self.query_float(f'CURR? MAX,{self.chan}')
        if setup.max_voltage > rated_voltage:
            raise InstrumentError(f'max_voltage {setup.max_voltage:g} V above the rating of '
                                  f'channel {self.channel}: {rated_voltage:g} V')
        if setup.max_current > rated_current:
            raise InstrumentError(f'max_current {setup.max_current:g} A above the rating of '
                                  f'channel {self.channel}: {rated_current:g} A')
        if setup.shared_instrument:
            self._check_shared_watchdog(setup.watchdog_delay)
        ovp_range = self.query_float(f'VOLT:PROT? MAX,{self.chan}')
        if setup.ovp_level > ovp_range:
            raise InstrumentError(f'over-voltage protection max_voltage + ovp_margin = '
                                  f'{setup.ovp_level:g} V above the range of channel '
                                  f'{self.channel}: {ovp_range:g} V')
        commands = [*self._limit_commands(setup.max_voltage, setup.max_current, setup.ovp_margin),
                    f'TRIG:TRAN:SOUR BUS,{self.chan}',
                    f'LIST:STEP AUTO,{self.chan}', f'LIST:TERM:LAST OFF,{self.chan}']
        if setup.watchdog_delay > 0:
            commands += [f'OUTP:PROT:WDOG:DEL {int(setup.watchdog_delay)}', 'OUTP:PROT:WDOG ON']
        else:
            commands += ['OUTP:PROT:WDOG OFF']
        commands += [f'OUTP:PROT:CLE {self.chan}']
        self.configure('configuring limits and protection', commands)
        return identity

    def _check_shared_watchdog(self, delay: float) -> None:
        """On a shared instrument the I/O watchdog is one for all channels: another driver may
        have armed it already, and then only with the same delay (the last one programmed
        would otherwise hold for every channel)."""
        armed = self.io.query('OUTP:PROT:WDOG?').strip() in ('1', '+1', 'ON')
        if not armed:
            return
        current = self.query_float('OUTP:PROT:WDOG:DEL?')
        if delay == 0:
            raise InstrumentError('shared_instrument: another driver armed the I/O watchdog '
                                  f'({current:g} s); this one would disarm it (delay 0)')
        if current != int(delay):
            raise InstrumentError(
                f'shared_instrument: the I/O watchdog of this instrument (global, for every '
                f'channel) is armed with {current:g} s by another driver; give every driver of '
                f'the instrument the same instrument_watchdog_delay (this one: {delay:g} s)')

    def _limit_commands(self, max_voltage: float, max_current: float,
                        ovp_margin: float) -> list[str]:
        return [f'CURR {max_current:.9g},{self.chan}',
                f'VOLT:PROT {max_voltage + ovp_margin:.9g},{self.chan}']

    def set_limits(self, max_voltage: float, max_current: float, ovp_margin: float) -> None:
        self.configure('programming the limits',
                       self._limit_commands(max_voltage, max_current, ovp_margin))

    def emergency_off(self) -> bool:
        self.io.write(';:'.join(self._output_off_commands()))
        return self.io.query(f'OUTP? {self.chan}').strip() in ('0', '+0')

    def disarm_watchdog(self) -> None:
        self.configure('disarming the I/O watchdog', ['OUTP:PROT:WDOG OFF'])

    def load(self, pwm: PwmSchedule, output_on: bool, count: int | None = None) -> None:
        problem = self.check_pwm(pwm)
        if problem:
            raise InstrumentError(problem)
        if count is not None and not 1 <= count <= self.max_list_count:
            raise InstrumentError(f'list count {count} outside 1..{self.max_list_count}')
        runs = run_lengths(pwm.voltages())
        volts = ','.join(f'{v:.9g}' for v, _ in runs)
        dwells = ','.join(f'{count * pwm.step_ns / 1e9:.6f}' for _, count in runs)
        self.configure('loading the list', [
            f'ABOR:TRAN {self.chan}', f'VOLT 0,{self.chan}', f'LIST:VOLT {volts},{self.chan}',
            f'LIST:DWEL {dwells},{self.chan}',
            f'LIST:COUN {"INF" if count is None else count},{self.chan}',
            f'VOLT:MODE LIST,{self.chan}'])
        # Only a list the instrument accepted turns the output on (at the 0 V fixed level).
        # From off, a protection latched meanwhile (its watchdog while the driver was stopped,
        # over-voltage) is cleared first: the driver starts from off only on a command after
        # it was activated, i.e. re-armed by the operator after any protection fault, and the
        # output was off (OUTP OFF) since, so clearing it cannot bring an old level back.
        arm = [] if output_on else [f'OUTP:PROT:CLE {self.chan}', f'OUTP ON,{self.chan}']
        self.configure('arming the list', [*arm, f'INIT:TRAN {self.chan}'])

    def trigger(self) -> None:
        # TRIG:TRAN (@n), not *TRG: *TRG starts the initiated list of every channel, which on
        # an instrument shared by several drivers would start another driver's list early.
        self.configure('triggering the list', [f'TRIG:TRAN {self.chan}'])

    def stop(self) -> None:
        self.configure('turning the output off', self._output_off_commands())

    def _output_off_commands(self) -> list[str]:
        return [f'ABOR:TRAN {self.chan}', f'VOLT 0,{self.chan}', f'OUTP OFF,{self.chan}',
                f'VOLT:MODE FIX,{self.chan}']

    def read_back(self) -> Readback:
        command = f'MEAS:VOLT? {self.chan};:MEAS:CURR? {self.chan};:STAT:OPER:COND? {self.chan}'
        reply = self.io.query(command)
        try:
            voltage_text, current_text, condition_text = reply.split(';')
            voltage, current = float(voltage_text), float(current_text)
            condition = int(float(condition_text))
        except ValueError:
            raise self._stale(command, reply) from None
        return Readback(voltage=voltage, current=current,
                        current_limited=bool(condition & OPERATION_CC),
                        list_running=bool(condition & OPERATION_TRANSIENT_ACTIVE),
                        output_disabled=bool(condition & OPERATION_OFF))


# N6700 STATus:OPERation condition bits used by the profile.
OPERATION_CV = 1
OPERATION_CC = 2
OPERATION_OFF = 4
OPERATION_WAITING_FOR_TRANSIENT_TRIGGER = 16
OPERATION_TRANSIENT_ACTIVE = 64

PROFILES: dict[str, type[SupplyProfile]] = {KeysightN6700.name: KeysightN6700}


def make_profile(name: str, io, channel: int = 1) -> SupplyProfile:
    """The profile called `name` on transport `io`; ValueError listing the known ones."""
    try:
        cls = PROFILES[name]
    except KeyError:
        raise ValueError(f'profile must be one of {sorted(PROFILES)}, got {name!r}') from None
    return cls(io, channel)


def profile_names() -> list[str]:
    return sorted(PROFILES)
