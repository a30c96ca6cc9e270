"""sim_node's part in lockstep simulated time (`pacing: lockstep`; the handshake and why:
capsubot_common.lockstep).

The simulator is the clock owner: it advances in whole chunks (so the integration splits
at the same instants on every run) only as far as `ClockGate.allowance` lets it, publishes
its progress (its state and tracking counts, `clock_owner` true) at least every
REPORT_INTERVAL_NS of simulated time and whenever it must wait, and takes its schedules
counted like any participant's inputs. It names the participant it waits for in its
diagnostics and its log, and pauses, saying why, when one disappears without leaving; one
that leaves in order is no longer waited for. Everything here runs in sim_node's simulation
thread; the progress of the others is posted there by the executor's callback.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from capsubot_common.lockstep import FOREVER_NS, NS_PER_S, ClockGate, Progress
from capsubot_common.ros_lockstep import LockstepLink

# Simulated ns between progress reports while running (and /clock with them): each report
# costs every participant an executor turn; half of the 0.1 s lead keeps the pipeline full.
REPORT_INTERVAL_NS = 50_000_000
WAIT_LOG_AFTER_S = 5.0           # wall s of waiting for one participant before it is logged
WAIT_LOG_EVERY_S = 10.0          # wall s between such log lines


def _seconds(t_ns: int) -> str:
    return f'{t_ns / NS_PER_S:.6f} s'


class LockstepPacing:
    """The clock gate, the progress link and what the simulator reports about them."""

    def __init__(self, node, required: Iterable[str], schedule_topic: str,
                 outputs: Iterable[str], chunk_ns: int, post: Callable, log):
        self.chunk_ns = int(chunk_ns)
        self.schedule_topic = schedule_topic
        self.gate = ClockGate(node.get_fully_qualified_name(), required, [schedule_topic],
                              step_ns=self.chunk_ns)
        self.link = LockstepLink(node, outputs=outputs, clock_owner=True, book=False,
                                 on_progress=lambda progress: post(self.record, progress))
        self._log = log
        self.blocked = False
        self.bound_by: str | None = None
        self._waiting_since = time.monotonic()
        self._next_wait_log = 0.0
        self._reported_left: set[str] = set()

    def record(self, progress: Progress) -> None:
        self.gate.record(progress)

    def schedule_taken(self, sequence: int) -> None:
        book = self.gate.book
        book.taken(self.schedule_topic, sequence)
        while book.warnings:
            self._log.warning(f'lockstep: {book.warnings.pop(0)}')

    def limit(self, sim_ns: int, target_ns: int) -> int:
        """`target_ns` (from the wall-clock pacer) bounded by what the participants allow,
        on the chunk grid; sets `blocked` when that is no advance at all."""
        allowance = self.gate.allowance()
        allowed = allowance.until_ns
        limit = target_ns if allowed >= FOREVER_NS else max(sim_ns, allowed // self.chunk_ns * self.chunk_ns)
        limited = min(target_ns, limit)
        blocked = limited <= sim_ns < target_ns
        if blocked and (not self.blocked or allowance.bound_by != self.bound_by):
            self._waiting_since = time.monotonic()
        self.blocked, self.bound_by = blocked, allowance.bound_by
        if blocked:
            self._log_wait(sim_ns, allowance.reason)
        return limited

    def _log_wait(self, sim_ns: int, reason: str) -> None:
        now = time.monotonic()
        waited = now - self._waiting_since
        if waited < WAIT_LOG_AFTER_S or now < self._next_wait_log:
            return
        self._next_wait_log = now + WAIT_LOG_EVERY_S
        self._log.warning(f'lockstep: simulated time stands at {_seconds(sim_ns)} for '
                          f'{waited:.0f} s: {reason or self.waiting_text()}')

    def waiting_text(self) -> str:
        node = self.bound_by
        if node is None:
            return ''
        progress = self.gate.book.participants.get(node)
        done = '' if progress is None else f' (done until {_seconds(progress.done_until_ns)})'
        return f'waiting for {node}{done}'

    def report(self, sim_ns: int, force: bool = False) -> bool:
        """The simulator's progress: at sim_ns it has published every sample up to it; True
        when it was published (it is due every REPORT_INTERVAL_NS and whenever it waits)."""
        last = self.link.reported_ns
        if force or self.blocked or last is None or sim_ns - last >= REPORT_INTERVAL_NS:
            return self.link.report(sim_ns)
        return False

    def problems(self) -> list[str]:
        """Why the simulation must pause now: participants gone from the graph without
        leaving (forgotten, so that a resume goes on without them). One that left in order
        is only logged: its last messages were taken, and nobody waits for it any more."""
        found = []
        for node in self.link.vanished(list(self.gate.book.participants)):
            self.gate.book.forget(node)
            found.append(f'lockstep participant {node} disappeared without leaving')
        for node in self.gate.book.left:
            if node not in self._reported_left:
                self._reported_left.add(node)
                self._log.info(f'lockstep participant {node} left; no longer waiting for it')
        return found

    def values(self) -> dict[str, str]:
        """Diagnostic key-value pairs."""
        participants = self.gate.book.participants
        return {
            'pacing': 'lockstep',
            'lockstep_waiting_for': (self.waiting_text() + f' for {time.monotonic() - self._waiting_since:.1f} s'
                                     if self.blocked else ''),
            'lockstep_missing': ' '.join(self.gate.missing()),
            'lockstep_participants': ' '.join(f'{node}@{progress.done_until_ns / NS_PER_S:.6f}'
                                              for node, progress in sorted(participants.items())),
        }
