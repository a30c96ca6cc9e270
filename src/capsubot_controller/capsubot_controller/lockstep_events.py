"""The controller's inputs in lockstep simulated time, released in the order of simulated
time (no rclpy; the handshake: capsubot_common.lockstep).

In lockstep the controller decides at instants of simulated time that no delivery order
can change: its control steps at exact multiples of its period, each `/cmd_vel` at the
time its publisher's progress says it was sent, each schedule from its start time (a
schedule tells the controller about the period that runs from then on). `due(horizon)`
gives them, in that order, up to the horizon the controller's progress book allows.
"""
from __future__ import annotations

import heapq
import itertools
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

SCHEDULE, COMMAND, TICK = 'schedule', 'command', 'tick'


class LockstepEvents:
    """Commands and schedules taken but not yet acted on, and the control steps' grid.

    tick_ns: the control period (ns of simulated time); steps fall on its multiples.
    """

    def __init__(self, tick_ns: int):
        self.tick_ns = self._checked(tick_ns)
        self.done_ns = -1  # every event up to this time was released
        self._next_tick_ns = 0
        self._commands: deque[tuple[int, Any]] = deque()
        self._schedules: list[tuple[int, int, Any]] = []
        self._order = itertools.count()

    @staticmethod
    def _checked(tick_ns: int) -> int:
        if tick_ns < 1:
            raise ValueError(f'the control period must be >= 1 ns, got {tick_ns}')
        return int(tick_ns)

    def start(self, at_ns: int) -> None:
        """Lockstep begins at `at_ns` (the first horizon): the first step is the first
        multiple of the period at or after it."""
        self.done_ns = int(at_ns) - 1
        self._next_tick_ns = -(-int(at_ns) // self.tick_ns) * self.tick_ns

    def set_tick(self, tick_ns: int) -> None:
        """A new control period: steps on its multiples from the next one after done_ns."""
        self.tick_ns = self._checked(tick_ns)
        self._next_tick_ns = (self.done_ns // self.tick_ns + 1) * self.tick_ns

    def command(self, sequence: int, message: Any) -> None:
        """A /cmd_vel taken, with its DDS publication sequence number."""
        self._commands.append((sequence, message))

    def schedule(self, start_ns: int, message: Any) -> None:
        """A schedule taken; it is released at its start time."""
        heapq.heappush(self._schedules, (start_ns, next(self._order), message))

    def due(self, horizon_ns: int, arrival_ns: Callable[[int], int | None]
            ) -> Iterator[tuple[str, int, Any]]:
        """(kind, time ns, message) of every event up to `horizon_ns`, in time order; at one
        instant schedules first, then commands, then the control step.

        arrival_ns(sequence): when a command was sent (None: its publisher reports no
        progress; it counts as sent now). A command from before done_ns (a publisher that
        joined late) is released at once.
        """
        while True:
            tick = self._next_tick_ns
            command_at = None
            if self._commands:
                sent = arrival_ns(self._commands[0][0])
                command_at = max(self.done_ns, horizon_ns if sent is None else sent)
            at = tick if command_at is None else min(tick, command_at)
            if at > horizon_ns:
                break
            while self._schedules and self._schedules[0][0] <= at:
                start, _, message = heapq.heappop(self._schedules)
                yield SCHEDULE, max(start, self.done_ns), message
            if command_at is not None and command_at <= tick:
                _, message = self._commands.popleft()
                yield COMMAND, command_at, message
            else:
                self._next_tick_ns = tick + self.tick_ns
                yield TICK, tick, None
            self.done_ns = max(self.done_ns, at)
        self.done_ns = max(self.done_ns, horizon_ns)
