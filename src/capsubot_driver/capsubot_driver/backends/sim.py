"""SimBackend: the schedule message itself is the output, executed by the simulator node (no rclpy)."""
from __future__ import annotations

import re
import threading
from collections.abc import Mapping
from dataclasses import replace

from ..core import ScheduleEvent
from ..schedule import PwmSchedule
from .base import BackendStatus, OutputBackend

_SIM_REJECTION = re.compile(r'^schedule (\d+) rejected: (.*)$', re.S)
_SIM_LATE = re.compile(r'^schedule (\d+) late: (.*)$', re.S)


class SimBackend(OutputBackend):
    """The simulator executes /capsubot/schedule; it reports back through its diagnostics."""

    name = 'sim'

    def __init__(self, topic: str = '/capsubot/schedule'):
        self._status = BackendStatus(backend=self.name, resource=topic,
                                     identity='capsubot simulator (executes the schedule topic)',
                                     connected=True)
        self._lock = threading.Lock()
        self._reported = {'rejected': 0, 'late': 0}  # highest sequence reported per kind

    def start(self) -> None:
        return None

    def check(self, pwm: PwmSchedule) -> str:
        return ''

    def apply(self, event: ScheduleEvent) -> None:
        with self._lock:
            self._status = replace(self._status, output_enabled=event.output_on,
                                   running=event.output_on, applied_sequence=event.sequence)

    def observe_simulator(self, values: Mapping[str, str]) -> None:
        """The simulator's diagnostic values: a rejection of the applied schedule is a fault
        (output off, fault_kind 'instrument'); an accepted one clears the error count."""
        with self._lock:
            status = self._status
            applied = status.applied_sequence
            rejection = _SIM_REJECTION.match(values.get('last_rejection', ''))
            if rejection and int(rejection.group(1)) == applied > self._reported['rejected']:
                self._reported['rejected'] = applied
                reason = f'simulator rejected schedule {applied}: {rejection.group(2)}'
                self._status = replace(
                    status, output_enabled=False, running=False, fault=reason, last_fault=reason,
                    fault_kind='instrument', fault_count=status.fault_count + 1,
                    consecutive_errors=status.consecutive_errors + 1,
                    instrument_errors=(status.instrument_errors + (reason,))[-10:])
                return
            late = _SIM_LATE.match(values.get('last_late', ''))
            # An off schedule takes effect at once anyway: only a late start of an output counts.
            if late and status.output_enabled and int(late.group(1)) == applied > self._reported['late']:
                self._reported['late'] = applied
                self._status = replace(status, late_schedules=status.late_schedules + 1)
                status = self._status
            pending = {int(item.split('@')[0]) for item in values.get('pending', '').split()
                       if item.split('@')[0].isdigit()}
            active = values.get('active_sequence', '')
            if applied and (applied in pending or active == str(applied)):
                self._status = replace(status, fault='', consecutive_errors=0)

    def status(self) -> BackendStatus:
        with self._lock:
            return self._status

    def close(self, timeout: float) -> bool:
        with self._lock:
            self._status = replace(self._status, output_enabled=False, running=False)
        return True
