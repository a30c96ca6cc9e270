"""The driver's commands in lockstep simulated time, released in stamp order with the
command watchdog's checks between them (no rclpy; the handshake: capsubot_common.lockstep).

In lockstep the driver acts on a PWM command at its stamp, never at the moment it arrived,
and checks its command watchdog at exact multiples of its check period of simulated time,
up to the horizon its progress book allows: so a starved commander does not trip the
watchdog, and the same commands give the same schedules on any machine.
"""
from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator
from typing import Any

COMMAND, WATCHDOG = 'command', 'watchdog'


class LockstepCommands:
    """Commands taken but not yet acted on; check_ns: the watchdog's check period (ns)."""

    def __init__(self, check_ns: int):
        if check_ns < 1:
            raise ValueError(f'the watchdog check period must be >= 1 ns, got {check_ns}')
        self.check_ns = int(check_ns)
        self.done_ns = -1
        self._commands: list[tuple[int, int, Any]] = []
        self._order = itertools.count()

    def start(self, at_ns: int) -> None:
        """Lockstep begins at `at_ns`: nothing before it is checked."""
        self.done_ns = int(at_ns) - 1

    def command(self, stamp_ns: int, message: Any) -> None:
        heapq.heappush(self._commands, (int(stamp_ns), next(self._order), message))

    def due(self, horizon_ns: int) -> Iterator[tuple[str, int, Any]]:
        """(kind, time ns, command or None) up to `horizon_ns` in time order: each command
        at its stamp (one stamped before done_ns at done_ns), each watchdog check at a
        multiple of check_ns; at one instant the command first."""
        while True:
            check = (self.done_ns // self.check_ns + 1) * self.check_ns
            command_at = max(self._commands[0][0], self.done_ns) if self._commands else None
            at = check if command_at is None else min(check, command_at)
            if at > horizon_ns:
                break
            if command_at is not None and command_at <= check:
                _, _, message = heapq.heappop(self._commands)
                self.done_ns = command_at
                yield COMMAND, command_at, message
            else:
                self.done_ns = check
                yield WATCHDOG, check, None
        self.done_ns = max(self.done_ns, horizon_ns)
