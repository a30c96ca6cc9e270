"""What sim_node reports on /diagnostics (no rclpy).

`SimulatorStatus` counts the schedules (accepted, late, rejected), keeps the latest
rejection and late start, the real-time factor achieved and how late the states went out
in real time, and makes the diagnostic status from them: WARN with the problem as its
message for PROBLEM_HOLD_NS (wall time) after a schedule was rejected or started late, so
that a monitor sampling it sees the problem, else OK 'running' or 'paused'.
"""
from __future__ import annotations

import math

import numpy as np

from .simulator import NS_PER_S

PROBLEM_HOLD_NS = 5 * NS_PER_S  # wall time the status stays WARN after a rejection or late start
RATE_WINDOW_NS = NS_PER_S // 2  # wall time over which the achieved real-time factor is measured
OK, WARN = 'ok', 'warn'


class SimulatorStatus:
    """Counters and problems of one simulator; times are time.monotonic_ns() (wall)."""

    def __init__(self, wall_ns: int, sim_ns: int):
        self.counts = {'accepted': 0, 'late': 0, 'rejected': 0}
        self.last_rejection = ''
        self.last_late = ''
        self._problem = ''
        self._problem_until_ns = 0
        self._rate_mark = (wall_ns, sim_ns)
        self._achieved_factor = math.nan
        self._lateness: list[np.ndarray] = []

    def rejected(self, text: str, wall_ns: int) -> None:
        self.counts['rejected'] += 1
        self.last_rejection = text
        self._hold(text, wall_ns)

    def accepted(self, late_text: str, wall_ns: int) -> None:
        """An accepted schedule; `late_text` when it started late ('' on time)."""
        self.counts['accepted'] += 1
        if late_text:
            self.counts['late'] += 1
            self.last_late = late_text
            self._hold(late_text, wall_ns)

    def _hold(self, text: str, wall_ns: int) -> None:
        self._problem = text
        self._problem_until_ns = wall_ns + PROBLEM_HOLD_NS

    def add_lateness(self, lateness_ns: np.ndarray) -> None:
        """How late (ns) a batch of states went out after their instants (real time)."""
        self._lateness.append(lateness_ns)

    def report(self, wall_ns: int, sim_ns: int, idle: bool, values: dict[str, str]
               ) -> tuple[str, str, dict[str, str]]:
        """(level, message, key-value pairs): `values` (the simulator's own state) with the
        counters, the achieved factor and the lateness since the last report; `idle` when
        paused or at end_time."""
        wall_mark, sim_mark = self._rate_mark
        if wall_ns - wall_mark >= RATE_WINDOW_NS:
            self._achieved_factor = (sim_ns - sim_mark) / (wall_ns - wall_mark)
            self._rate_mark = (wall_ns, sim_ns)
        if self._problem and wall_ns < self._problem_until_ns:
            level, message = WARN, self._problem
        else:
            level, message = OK, 'paused' if idle else 'running'
        lateness = np.concatenate(self._lateness) if self._lateness else np.zeros(0)
        self._lateness = []
        values = dict(values)
        values['real_time_factor_achieved'] = f'{self._achieved_factor:.3f}'
        values.update({name: str(count) for name, count in self.counts.items()})
        values['last_rejection'] = self.last_rejection
        values['last_late'] = self.last_late
        for name, statistic in (('p50', lambda a: np.percentile(a, 50)),
                                ('p99', lambda a: np.percentile(a, 99)), ('max', np.max)):
            values[f'state_lateness_{name}_ms'] = (f'{statistic(lateness) / 1e6:.4f}'
                                                   if lateness.size else '')
        return level, message, values
