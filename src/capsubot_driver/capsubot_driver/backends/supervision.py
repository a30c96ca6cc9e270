"""The SCPI backend's supervision deadline: how stale what the driver knows about the output may
be (monotonic nanoseconds, no I/O).

While the output may be on, every reply must arrive within `deadline` of the last confirmed
one, counted from the time that query was *sent* (the state it reports is at least that
old). A supply that answers later, or not at all, is a lost link however long `visa_timeout`
is: the backend gives the transport the reply deadline, which cuts the wait short, and turns
the output off on a fresh connection. A worker that did not even get to ask in time (the
process was stopped or starved) finds the deadline passed before it asks: it first reads
back what the output does, then turns it off and reports both (fault kind 'supervision').
Until then `stale()` makes the status say that the output is unknown. So that slow replies
are never taken for a worker that did not run, the next read-back is asked no later than
MIN_REPLY_BUDGET before the deadline (`ask_in_ns`): a lapse means the worker was late by more
than that. While the output is off nothing is supervised: replies then wait `visa_timeout`.
"""
from __future__ import annotations

from dataclasses import replace

from ..core import MIN_REPLY_BUDGET
from .base import BackendStatus

DEFAULT_SUPERVISION_DEADLINE = 0.5  # s: driver_node's supervision_deadline default


class SupervisionLapse(Exception):
    """The last confirmed reply is older than the deadline and nobody is waiting for one."""

    def __init__(self, age_s: float):
        super().__init__(f'no confirmed reply for {age_s:.2f} s')
        self.age_s = age_s


class Supervision:
    """The last confirmed reply and the deadline; `output_may_be_on` says when they count."""

    def __init__(self, deadline_s: float, readback_period_s: float):
        if not deadline_s > readback_period_s:
            raise ValueError(f'supervision deadline ({deadline_s!r} s) must be longer than the '
                             f'read-back period ({readback_period_s!r} s)')
        self.deadline_ns = round(deadline_s * 1e9)
        self.confirmed_ns = 0

    def confirm(self, sent_ns: int) -> None:
        """A query sent at `sent_ns` was answered."""
        self.confirmed_ns = sent_ns

    def reply_deadline_ns(self, output_may_be_on: bool) -> int | None:
        """By when the next reply must arrive (None: no deadline, the output is off)."""
        return self.confirmed_ns + self.deadline_ns if output_may_be_on else None

    def ask_in_ns(self, now_ns: int, period_ns: int, output_may_be_on: bool) -> int:
        """In how long to ask the next read-back: `period_ns`, or while supervising sooner if
        its reply would otherwise have less than MIN_REPLY_BUDGET before the deadline."""
        if not output_may_be_on:
            return period_ns
        latest = self.confirmed_ns + self.deadline_ns - round(MIN_REPLY_BUDGET * 1e9) - now_ns
        return max(0, min(period_ns, latest))

    def check(self, now_ns: int, output_may_be_on: bool) -> None:
        """Raise SupervisionLapse when the deadline has passed before the next question."""
        age_ns = now_ns - self.confirmed_ns
        if output_may_be_on and age_ns > self.deadline_ns:
            raise SupervisionLapse(age_ns / 1e9)

    def stale(self, status: BackendStatus, now_ns: int) -> BackendStatus:
        """`status`, saying the output is unknown when its supervised_until_ns has passed."""
        until = status.supervised_until_ns
        if not status.connected or until is None or now_ns <= until:
            return status
        age = (now_ns - until + self.deadline_ns) / 1e9
        note = (f'unknown: no confirmed reply for {age:.2f} s (supervision_deadline '
                f'{self.deadline_ns / 1e9:g} s); reading back')
        return replace(status, output_known=False, output_note=note,
                       fault=status.fault or f'supervision lapsed: {note}')

    def lapse_reason(self, age_s: float, output_disabled: bool, commanded_on: bool) -> str:
        """The fault after a lapse, with what the read-back then showed."""
        if not output_disabled:
            seen = 'on; turned off now'
        elif commanded_on:
            seen = 'off: the supply had turned it off by itself (its I/O watchdog or protection)'
        else:
            seen = 'off'
        return (f'supervision lapsed: no confirmed reply for {age_s:.2f} s (supervision_deadline '
                f'{self.deadline_ns / 1e9:g} s; the driver did not run: stopped or starved); '
                f'the output was {seen}')
