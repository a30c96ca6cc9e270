"""The driver's decisions, without ROS: limits, glitch-free changes, stops, watchdog.

`DriverCore` turns PWM commands into `ScheduleEvent`s (what the node
publishes on /capsubot/schedule and hands to the backend). All times are
integer nanoseconds of one clock (the node's ROS clock), so the same logic
runs in wall time and in simulated time.

Rules:
- A command is checked against the limits and the step grid before anything
  changes; a rejected command raises `CommandRejected` and leaves the output
  as it was.
- A changed PWM starts at the first period boundary of the schedule in
  effect at `now + lead_time` (never cutting a pulse); from a stopped output
  it starts at `now + lead_time`. A command equal on the grid to the latest
  schedule emits nothing (it only feeds the watchdog).
- Stops (zero amplitude, watchdog, deactivate, fault...) are immediate:
  they start at `now` and supersede any schedule that has not started. In
  lockstep simulated time (`stops_after_lead`) a commanded or watchdog stop
  starts `lead_time` after its stamp like any change, because the simulator
  may already run that far ahead (capsubot_common.lockstep); `force_off`
  (lifecycle, faults) stays immediate.
- Only accepted commands feed the watchdog: a stream of invalid commands
  does not keep the output alive. The watchdog cannot be disabled
  (command_timeout > 0).
- A non-zero amplitude below MIN_AMPLITUDE (1 mV) is rejected: it is no
  voltage a supply can program, and 0 is the way to stop.
- `last_rejection` describes the latest command: empty once a command is
  accepted again.
- At run time limits only tighten (`Limits.loosening`); the node refuses
  the rest.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .schedule import PwmSchedule, next_boundary_ns, quantise, seconds_to_ns

MIN_AMPLITUDE = 0.001  # V: the smallest non-zero amplitude accepted
# s: the least time a read-back must have for its reply within the supervision deadline (a
# real N6700 takes ~20 ms per MEAS; the read-back asks two and the status, over a LAN).
MIN_REPLY_BUDGET = 0.1


class CommandRejected(ValueError):
    """A command the driver refuses; `str(error)` names the field and the limit."""


@dataclass(frozen=True)
class Limits:
    """Safety limits checked before anything reaches the output (SI units)."""

    max_voltage: float
    min_period: float
    max_period: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_voltage) and self.max_voltage > 0.0):
            raise ValueError(f'max_voltage must be > 0 V, got {self.max_voltage!r}')
        if not (math.isfinite(self.min_period) and self.min_period > 0.0):
            raise ValueError(f'min_period must be > 0 s, got {self.min_period!r}')
        if not (math.isfinite(self.max_period) and self.max_period >= self.min_period):
            raise ValueError(f'max_period ({self.max_period!r} s) must be >= '
                             f'min_period ({self.min_period!r} s)')

    def loosening(self, new: Limits) -> str:
        """How `new` loosens these limits ('' when it only keeps or tightens them)."""
        if new.max_voltage > self.max_voltage:
            return f'max_voltage {new.max_voltage:g} V is above the current {self.max_voltage:g} V'
        if new.min_period < self.min_period:
            return f'min_period {new.min_period:g} s is below the current {self.min_period:g} s'
        if new.max_period > self.max_period:
            return f'max_period {new.max_period:g} s is above the current {self.max_period:g} s'
        return ''

    def violation(self, pwm: PwmSchedule) -> str:
        """Why `pwm` breaks these limits, or '' when it does not."""
        if pwm.amplitude > self.max_voltage:
            return f'amplitude {pwm.amplitude:g} V above max_voltage {self.max_voltage:g} V'
        for label, value in (('period', pwm.requested_period), ('quantised period', pwm.period)):
            if value < self.min_period:
                return f'{label} {value:g} s below min_period {self.min_period:g} s'
            if value > self.max_period:
                return f'{label} {value:g} s above max_period {self.max_period:g} s'
        return ''


@dataclass(frozen=True)
class ScheduleEvent:
    """One schedule the driver emits: `pwm` from `start_ns` on, or output off (pwm None)."""

    sequence: int
    stamp_ns: int
    start_ns: int
    pwm: PwmSchedule | None
    reason: str

    @property
    def output_on(self) -> bool:
        return self.pwm is not None


class DriverCore:
    """Limits, timeline of emitted schedules, stops and the command watchdog."""

    def __init__(self, step: float, limits: Limits, lead_time: float, command_timeout: float,
                 output_check: Callable[[PwmSchedule], str] | None = None,
                 first_sequence: int = 1):
        """`output_check(pwm)` says why the output device cannot run `pwm` ('' if it can)."""
        quantise(1.0, 0.5, 0.0, step)  # validates the step
        self.step = step
        self.limits = limits
        self.output_check = output_check
        self.lead_time = self._checked_seconds('schedule_lead_time', lead_time)
        self.command_timeout = self._checked_seconds('command_timeout', command_timeout)
        if self.command_timeout <= 0.0:
            raise ValueError(f'command_timeout must be > 0 s (the command watchdog cannot be '
                             f'disabled), got {command_timeout!r}')
        if first_sequence < 1:
            raise ValueError(f'first_sequence must be >= 1, got {first_sequence}')
        self.sequence = first_sequence - 1
        self.stops_after_lead = False
        self.stop_reason = ''
        self.last_rejection = ''
        self._events: list[ScheduleEvent] = []
        self._last_command_ns: int | None = None

    @staticmethod
    def _checked_seconds(name: str, value: float) -> float:
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f'{name} must be >= 0 s, got {value!r}')
        return float(value)

    # -- queries -------------------------------------------------------
    @property
    def latest(self) -> ScheduleEvent | None:
        """The last schedule emitted (it may not have started yet)."""
        return self._events[-1] if self._events else None

    def in_effect(self, time_ns: int) -> ScheduleEvent | None:
        """The schedule the output follows at `time_ns` (None before the first one)."""
        current = None
        for event in self._events:
            if event.start_ns <= time_ns:
                current = event
        return current

    # -- commands ------------------------------------------------------
    def command(self, period: float, duty: float, amplitude: float,
                now_ns: int) -> ScheduleEvent | None:
        """Apply a PWM command; the new schedule, None when nothing changes.

        Raises CommandRejected (and records it in `last_rejection`) when the
        command breaks a limit or cannot be put on the grid.
        """
        try:
            if not math.isfinite(amplitude) or amplitude < 0.0:
                raise CommandRejected(f'amplitude must be a finite voltage >= 0 V, got {amplitude!r}')
            if amplitude == 0.0:
                self._last_command_ns = now_ns
                self.last_rejection = ''
                return self.stop('stop', now_ns)
            if amplitude < MIN_AMPLITUDE:
                raise CommandRejected(f'amplitude {amplitude:g} V is below {MIN_AMPLITUDE:g} V, '
                                      'the smallest non-zero amplitude; send 0 to stop')
            try:
                pwm = quantise(period, duty, amplitude, self.step)
            except ValueError as error:
                raise CommandRejected(str(error)) from None
            problem = self.limits.violation(pwm)
            if not problem and self.output_check is not None:
                problem = self.output_check(pwm)
            if problem:
                raise CommandRejected(problem)
        except CommandRejected as rejection:
            self.last_rejection = str(rejection)
            raise
        self._last_command_ns = now_ns
        self.last_rejection = ''
        latest = self.latest
        if latest is not None and pwm.same_output(latest.pwm):
            return None
        earliest_ns = now_ns + seconds_to_ns(self.lead_time)
        reference = self.in_effect(earliest_ns)
        if reference is None or reference.pwm is None:
            start_ns = earliest_ns
        else:
            start_ns = next_boundary_ns(reference.start_ns, reference.pwm.period_ns, earliest_ns)
        self.stop_reason = ''
        return self._emit(now_ns, start_ns, pwm, 'command')

    def stop(self, reason: str, now_ns: int, stop_reason: str = '') -> ScheduleEvent | None:
        """Turn the output off now; None when it is off already and nothing is pending.

        `reason` goes into the schedule ("stop", "watchdog", "deactivate"...);
        `stop_reason` (empty for a commanded stop) into the supply state.
        """
        self.stop_reason = stop_reason
        latest = self.latest
        if latest is not None and latest.pwm is None:
            return None
        start_ns = now_ns + seconds_to_ns(self.lead_time) if self.stops_after_lead else now_ns
        return self._emit(now_ns, start_ns, None, reason)

    def force_off(self, reason: str, now_ns: int, stop_reason: str = '') -> ScheduleEvent:
        """Always emit an off schedule (lifecycle transitions, faults): idempotent for the output."""
        self.stop_reason = stop_reason
        return self._emit(now_ns, now_ns, None, reason)

    def check_watchdog(self, now_ns: int) -> ScheduleEvent | None:
        """Stop the output when no command was accepted for `command_timeout`."""
        latest = self.latest
        if latest is None or latest.pwm is None:
            return None
        if now_ns < latest.stamp_ns:
            return self.stop('clock', now_ns,
                             f'clock jumped back {(latest.stamp_ns - now_ns) / 1e9:.3f} s')
        if self._last_command_ns is None:
            return None
        if now_ns - self._last_command_ns > seconds_to_ns(self.command_timeout):
            return self.stop('watchdog', now_ns,
                             f'watchdog: no command for {self.command_timeout:.2f} s')
        return None

    def set_limits(self, limits: Limits, now_ns: int) -> ScheduleEvent | None:
        """New limits; stops the output (reason "limits") when the latest schedule breaks them."""
        self.limits = limits
        latest = self.latest
        if latest is None or latest.pwm is None:
            return None
        problem = limits.violation(latest.pwm)
        if not problem:
            return None
        return self.stop('limits', now_ns, f'limits changed: running schedule has {problem}')

    def _emit(self, now_ns: int, start_ns: int, pwm: PwmSchedule | None,
              reason: str) -> ScheduleEvent:
        self.sequence += 1
        event = ScheduleEvent(self.sequence, now_ns, start_ns, pwm, reason)
        current = self.in_effect(now_ns)
        self._events = [e for e in self._events
                        if e.start_ns < start_ns and (e is current or e.start_ns > now_ns)]
        self._events.append(event)
        return event


def watchdog_timing_problem(delay: float, readback_period: float, supervision_deadline: float,
                            query_delay: float = 0.0) -> str:
    """Why these SCPI timings (s) do not fit the instrument's I/O watchdog `delay` (s), or ''.

    Every read-back must have time to be answered within the supervision
    deadline (at least MIN_REPLY_BUDGET after the read-back period and the
    query delay); the read-backs must feed the watchdog at least twice per
    delay; and a supply that slows down or goes silent must be noticed (at
    worst one read-back period plus the deadline) within the delay, so that
    the driver turns it off on a fresh connection before the supply's own
    watchdog would. visa_timeout plays no part: the deadline cuts it short.
    delay 0 (watchdog not armed) is checked elsewhere.
    """
    if 0.0 < delay < 2 * readback_period:
        return (f'readback_rate {1.0 / readback_period:g} Hz too slow to keep the instrument '
                f'watchdog ({delay:g} s) fed: needs >= {2.0 / delay:g} Hz')
    needed = readback_period + query_delay + MIN_REPLY_BUDGET
    if supervision_deadline < needed:
        return (f'supervision_deadline {supervision_deadline:g} s leaves a read-back no time to be '
                f'answered: it needs >= 1/readback_rate + query_delay + {MIN_REPLY_BUDGET:g} s '
                f'= {needed:g} s')
    if delay <= 0.0:
        return ''
    detection = readback_period + supervision_deadline
    if detection >= delay:
        return (f'1/readback_rate + supervision_deadline = {detection:g} s must be below '
                f'instrument_watchdog_delay {delay:g} s, so that the driver turns off a supply '
                'that answers too late (or not at all) before its own watchdog would')
    return ''
