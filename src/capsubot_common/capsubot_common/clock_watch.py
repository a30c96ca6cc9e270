"""Whether a program that follows simulated time still has a suite to follow (no rclpy).

A program on /clock (use_sim_time) only moves while the clock owner (the simulator, or a
player with --clock) publishes it; once the owner is gone its ROS clock stands still and a
loop timed on it waits for ever. `ClockWatch` tells, from wall time, when that happened: no
/clock publisher on the graph any more (an owner that exited), no /clock message for
`silence_s` of wall time (one that died or hangs: a paused owner keeps publishing its
clock), or every subscriber of the program's command topic gone after there was one.
"""
from __future__ import annotations

import time
from collections.abc import Callable

CLOCK_SILENCE_S = 5.0
"""Wall seconds without a /clock message after which the clock owner counts as gone (a live
owner publishes its clock far more often, also while paused; the margin is for a machine
under load)."""


class ClockWatch:
    """Feed it `tick()` on every /clock message; ask `problem(...)` in the program's loop."""

    def __init__(self, silence_s: float = CLOCK_SILENCE_S,
                 wall_clock: Callable[[], float] = time.monotonic):
        if not silence_s > 0.0:
            raise ValueError(f'silence_s must be > 0 s, got {silence_s!r}')
        self.silence_s = silence_s
        self.wall_clock = wall_clock
        self.last_tick: float | None = None
        self.had_subscribers = False

    def tick(self) -> None:
        """A /clock message arrived."""
        self.last_tick = self.wall_clock()

    def problem(self, clock_publishers: int, subscribers: int, topic: str) -> str:
        """Why the program should stop ('' while the suite is there): `clock_publishers` on
        /clock and `subscribers` of its command `topic`, as the graph has them now."""
        if subscribers:
            self.had_subscribers = True
        elif self.had_subscribers:
            return f'{topic} has no subscriber any more: the suite stopped'
        if self.last_tick is None:
            return ''
        if clock_publishers == 0:
            return '/clock has no publisher any more: its owner (the simulator) is gone'
        silent = self.wall_clock() - self.last_tick
        if silent > self.silence_s:
            return (f'no /clock message for {silent:.1f} s of wall time: its owner (the '
                    'simulator) stopped or died')
        return ''
