"""Does the running suite keep up with its clock? (no rclpy)

`capsubot up` feeds this monitor what the nodes report and publishes its
verdict on /diagnostics and in its log, so a suite that cannot keep up with
real time (or with the requested real-time factor) says so instead of
silently driving slower. What it watches:

- the simulator's achieved real-time factor against the requested one
  (simulated time: the nodes then see a slower clock, but the simulator could
  not run at the asked rate); not in lockstep, where the clock waits for the
  nodes by design and the factor is only an upper bound;
- how late the simulator published its states (real time);
- schedules that reached the simulator after their start time (they start
  late, at the next period boundary or at once);
- the driver's watchdog stopping the output (no PWM command for its
  command_timeout: the commander fell behind or stopped; the driver's stop
  reason names who was publishing);
- gaps in the controller's status stream, on the controller's own clock
  (it re-publishes its command at publish_rate: a gap is a controller
  starved of CPU);
- the controller stopping for want of /cmd_vel (the command publisher
  stalled) while commands resume afterwards.
"""
from __future__ import annotations

import dataclasses

FACTOR_TOLERANCE = 0.9
"""Achieved real-time factor below this fraction of the requested one counts as falling behind."""
STATE_LATENESS_LIMIT_MS = 20.0
"""Simulator states published later than this after their instant (real time) count as late (ms)."""
CONTROLLER_GAP_PERIODS = 5.0
"""A controller status gap longer than this many publish periods counts as falling behind."""
MIN_CONTROLLER_GAP_S = 0.2
"""... and never shorter than this (s of the controller's clock)."""


@dataclasses.dataclass
class Problem:
    """One kind of falling behind: how often, the worst case, and the last description."""

    key: str
    count: int = 0
    worst: float = 0.0
    text: str = ''


class KeepUpMonitor:
    """Collects the signs of a suite that cannot keep up with its clock."""

    def __init__(self, sim_time: bool, real_time_factor: float, controller_rate: float = 20.0):
        self.sim_time = sim_time
        self.real_time_factor = real_time_factor
        self.controller_gap_ns = int(1e9 * max(MIN_CONTROLLER_GAP_S,
                                               CONTROLLER_GAP_PERIODS / controller_rate))
        self.problems: dict[str, Problem] = {}
        self._new: list[Problem] = []
        self._last_status_ns: int | None = None
        self._late_schedules = 0
        self._waiting_for_commands = False

    def _note(self, key: str, value: float, text: str, worse_is_larger: bool = True) -> None:
        problem = self.problems.get(key)
        if problem is None:
            problem = self.problems[key] = Problem(key, worst=value)
        problem.count += 1
        if problem.count == 1 or (value > problem.worst if worse_is_larger else value < problem.worst):
            problem.worst = value
        problem.text = text
        self._new.append(problem)

    # -- inputs ----------------------------------------------------------------
    def simulator_diagnostics(self, values: dict[str, str]) -> None:
        """The key/values of the simulator's /diagnostics status."""
        if values.get('paused') == 'True' or values.get('end_reached') == 'True':
            return
        achieved = _number(values.get('real_time_factor_achieved'))
        lockstep = values.get('pacing') == 'lockstep'
        if (self.sim_time and not lockstep and self.real_time_factor > 0 and achieved is not None
                and 0.0 < achieved < FACTOR_TOLERANCE * self.real_time_factor):
            self._note('simulator_rate', achieved,
                       f'the simulator runs at {achieved:.2f}x real time instead of the '
                       f'requested {self.real_time_factor:g}x', worse_is_larger=False)
        lateness = _number(values.get('state_lateness_max_ms'))
        if not self.sim_time and lateness is not None and lateness > STATE_LATENESS_LIMIT_MS:
            self._note('simulator_late', lateness,
                       f'the simulator published states up to {lateness:.0f} ms after their '
                       'instant (it falls behind the wall clock)')
        late = _number(values.get('late'))
        if late is not None and late > self._late_schedules:
            added = int(late) - self._late_schedules
            self._late_schedules = int(late)
            self._note('late_schedules', late,
                       f'{added} more schedule(s) reached the simulator after their start time '
                       f'({int(late)} in all): the driver\'s schedule_lead_time is shorter than '
                       'the delay to the simulator')

    def schedule(self, output_enabled: bool, reason: str) -> None:
        """A schedule the driver published."""
        if not output_enabled and reason == 'watchdog':
            self._note('watchdog', 1.0, 'the driver\'s watchdog stopped the output: no PWM command '
                                        'within its command_timeout (its commander fell behind or '
                                        'stopped)')

    def controller_status(self, stamp_ns: int, message: str) -> None:
        """A controller status: its stamp (ns, the controller's clock) and message."""
        previous, self._last_status_ns = self._last_status_ns, stamp_ns
        if previous is not None and stamp_ns - previous > self.controller_gap_ns:
            gap = (stamp_ns - previous) / 1e9
            self._note('controller_gap', gap,
                       f'controller_node published nothing for {gap:.2f} s of its clock '
                       '(starved of CPU)')
        timed_out = message.startswith('no /cmd_vel for')
        if timed_out and not self._waiting_for_commands:
            self._waiting_for_commands = True
        elif not timed_out and self._waiting_for_commands:
            self._waiting_for_commands = False
            self._note('cmd_vel_gap', 1.0, 'controller_node stopped the output for want of '
                                           '/cmd_vel and commands came again (the publisher '
                                           'stalled)')

    # -- outputs ---------------------------------------------------------------
    def take_new(self) -> list[Problem]:
        """Problems noted since the last call (each kind once)."""
        new, self._new = self._new, []
        return list({problem.key: problem for problem in new}.values())

    @property
    def keeping_up(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """One line: 'kept up' or each problem with its count and worst value."""
        if not self.problems:
            return 'the suite kept up with its clock'
        return 'the suite did not keep up with its clock: ' + '; '.join(
            f'{p.text} ({p.count} time{"s" if p.count > 1 else ""})' for p in self.problems.values())


def _number(text: str | None) -> float | None:
    try:
        return float(text) if text not in (None, '') else None
    except ValueError:
        return None
