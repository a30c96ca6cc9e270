"""Pacer: how far simulated time may run at a given wall-clock time (no rclpy).

Real time, a real-time factor, or as fast as possible, with pause, an end time and chunking (so a
node can serve callbacks between chunks); times are integer nanoseconds.
"""
from __future__ import annotations

import math

from capsubot_sim.sampling import NS_PER_S, seconds_to_ns


class Pacer:
    """How far simulated time may run at a wall-clock instant.

    real_time: simulated time is the wall clock (ns since the epoch) and
        runs on its own; pause is not available. The simulation may compute
        the next sample up to lead_ns before its instant, so that a node
        can publish it at the instant rather than after computing it.
    Otherwise simulated time starts where the simulator is and runs at
    real_time_factor times the wall clock, or as fast as possible for 0.
    Every advance ends on the grid of chunk_ns (whole multiples of it), so
    as-fast-as-possible runs split the integration at the same instants
    every time (bit-identical results), and a node can serve callbacks
    between chunks. end_ns (None = never) pauses the run there.
    max_lag_s: when the simulation falls behind the requested factor by
    more than this much wall time it stops trying to catch up.
    follow: simulated time is another simulator's clock (follow_to() with
        each /clock received): it advances up to the latest one, never
        further, in chunks; the clock owner alone has a real-time factor,
        pause and end.
    """

    def __init__(self, *, real_time: bool, real_time_factor: float = 1.0,
                 chunk_ns: int = 5_000_000, end_ns: int | None = None,
                 paused: bool = False, max_lag_s: float = 0.1, lead_ns: int = 500_000,
                 follow: bool = False):
        if chunk_ns < 1:
            raise ValueError(f'chunk must be >= 1 ns, got {chunk_ns}')
        if real_time and paused:
            raise ValueError('pause needs simulated time (publish_clock true)')
        if follow and (real_time or paused or end_ns is not None):
            raise ValueError('a follower of another clock has no real time, pause or end of its own')
        self.follow = follow
        self.followed_ns: int | None = None  # the latest clock received (follow)
        self.real_time = real_time
        self.chunk_ns = int(chunk_ns)
        self.end_ns = end_ns
        self.max_lag_ns = seconds_to_ns(max_lag_s)
        self.lead_ns = int(lead_ns)
        self.paused = paused
        self._factor = 1.0
        self._anchor: tuple[int, int] | None = None  # (wall ns, sim ns) where the factor applies from
        self.set_real_time_factor(real_time_factor)

    @property
    def real_time_factor(self) -> float:
        return self._factor

    def set_real_time_factor(self, factor: float) -> None:
        """1.0 = real time, 0 = as fast as possible; applies from the next advance."""
        if not (math.isfinite(factor) and 0.0 <= factor <= 1000.0):
            raise ValueError(f'real_time_factor must be in [0, 1000], got {factor!r}')
        self._factor = float(factor)
        self._anchor = None

    def follow_to(self, clock_ns: int) -> None:
        """The clock owner's time (ns) just received; time never goes back."""
        self.followed_ns = clock_ns if self.followed_ns is None else max(self.followed_ns, clock_ns)

    def pause(self) -> None:
        if self.follow:
            raise ValueError("a follower's time is the clock owner's: pause the owner")
        if self.real_time:
            raise ValueError('pause needs simulated time (publish_clock true)')
        self.paused = True

    def resume(self) -> None:
        self.paused = False
        self._anchor = None

    def _next_chunk_end(self, sim_ns: int) -> int:
        return (sim_ns // self.chunk_ns + 1) * self.chunk_ns

    def target(self, wall_ns: int, sim_ns: int, due_ns: int | None = None) -> int:
        """Simulated time (ns) to advance to now; sim_ns means wait.

        wall_ns: the system clock (ns since the epoch) in real-time mode, any
        monotonic clock otherwise. due_ns: the next sample instant; in real
        time, within lead_ns before it the target is that instant.
        """
        if self.real_time:
            if due_ns is not None and due_ns - self.lead_ns <= wall_ns < due_ns:
                return max(sim_ns, due_ns)
            return max(sim_ns, min(wall_ns, self._next_chunk_end(sim_ns)))
        if self.follow:
            if self.followed_ns is None:
                return sim_ns
            return max(sim_ns, min(self.followed_ns, self._next_chunk_end(sim_ns)))
        if self.paused or (self.end_ns is not None and sim_ns >= self.end_ns):
            return sim_ns
        limit = self._next_chunk_end(sim_ns)
        if self.end_ns is not None:
            limit = min(limit, self.end_ns)
        if self._factor == 0.0:
            return limit
        if self._anchor is None:
            self._anchor = (wall_ns, sim_ns)
        wall0, sim0 = self._anchor
        wanted = sim0 + int((wall_ns - wall0) * self._factor)
        if wanted - sim_ns > self.max_lag_ns * self._factor:  # cannot keep up: stop catching up
            self._anchor = (wall_ns - self.max_lag_ns, sim_ns)
            wanted = sim_ns + int(self.max_lag_ns * self._factor)
        return max(sim_ns, min(wanted, limit))

    def at_end(self, sim_ns: int) -> bool:
        """True once the run reached end_ns."""
        return self.end_ns is not None and sim_ns >= self.end_ns

    def wait_s(self, wall_ns: int, sim_ns: int, due_ns: int) -> float:
        """Wall seconds until simulated time reaches due_ns (a sample instant); 0 = go now.

        Returns 0.1 while paused or at the end (nothing to do but serve callbacks).
        """
        if self.real_time:
            return max(0.0, (due_ns - self.lead_ns - wall_ns) / NS_PER_S)
        if self.follow:  # the next /clock wakes the node's loop (it is posted to its inbox)
            return 0.0 if self.followed_ns is not None and self.followed_ns > sim_ns else 0.1
        if self.paused or self.at_end(sim_ns):
            return 0.1
        if self._factor == 0.0 or self._anchor is None:
            return 0.0
        wall0, sim0 = self._anchor
        due_wall = wall0 + (due_ns - sim0) / self._factor
        return max(0.0, (due_wall - wall_ns) / NS_PER_S)
