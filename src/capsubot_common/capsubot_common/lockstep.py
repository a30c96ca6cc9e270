"""Lockstep simulated time: the participants' progress and how far each may go (no rclpy).

In lockstep (sim_node `pacing: lockstep`, `capsubot up --sim-time --real-time-factor max`)
the simulator advances its clock only as far as the nodes that consume and produce
simulated time allow, so a run gives the same result on an idle and on a busy computer.

The handshake, and why:

1. Every participant (the simulator, controller, driver, recorder, `capsubot drive`, `pwm`,
   `sweep`, a test, later a tracker) publishes its `Progress` on one reliable topic: "I
   have taken every input stamped at or before `done_until` and published everything it
   caused", with the number of messages it has published on each of its topics so far.
   One topic for all, so that a participant needs no configuration to find the others;
   reliable and transient local, so that one that joins late learns where everybody is.
2. The counts make the chain causal without relying on delivery order across topics: DDS
   keeps the order of one writer's messages, not between topics, so a progress message can
   overtake the data it speaks of. A downstream participant takes an upstream one's
   progress as true only once it has taken that many messages on each of those topics
   (the DDS publication sequence number of the last message it took; `ProgressBook`).
   Its own progress is the least of its upstream participants' (the chain drive ->
   controller -> driver -> simulator) and of the clock owner's.
3. A participant that publishes what takes effect later declares its `lookahead`: the
   driver's schedules start no earlier than their command's stamp plus its schedule lead
   (its stops too, in lockstep). A consumer that acts on what it receives at those later
   times (the simulator starts schedules at their start, the controller uses a schedule
   from its start) may therefore run `lookahead` beyond the driver's progress. That is
   what lets the simulator compute ahead while the others catch up (pipelining, and the
   speed), and what breaks the loop controller -> driver -> controller. The simulator lets
   every other participant (the recorder, a tool) fall behind by at most a window of the
   same size, which bounds what any of them has queued, so none loses a message.
4. Decisions in lockstep depend on message stamps and simulated time, never on when a
   message arrived: the driver plans a schedule from its command's stamp, the controller
   ticks at exact multiples of its period and takes a `/cmd_vel` (which has no stamp) at
   the time its publisher's progress says it was sent (`ProgressBook.arrival_ns`).
5. A participant also reports the topics it takes (`inputs`) and the upstream participants
   it has heard from (`upstream`), and the simulator does not advance while one lacks a
   participant the simulator knows to publish one of its inputs (`ProgressBook.unheard`).
   DDS discovers each pair of processes on its own, seconds apart on a busy machine: a
   driver that has not discovered the controller yet sees no upstream, would run on with
   the clock, and the controller's commands (volatile: a reader not yet matched never gets
   them) would be lost without a trace.
6. A volatile message sent before a reader matched its writer never reaches that reader
   (DDS discovers each pair of endpoints on its own, seconds late on a busy machine). The
   recorder records every topic, statuses that no other participant takes included: the
   controller's first status, sent as lockstep begins, could miss it, and with the clock
   standing until the recorder took it, nothing would ever be sent again (seen once in a
   loaded run: the simulator waited for the recorder for ever). So a book may name inputs
   whose first messages may precede matching (`volatile_inputs`): until it has taken a
   message on such a topic, a progress's count there does not hold the progress back.
   From its first message on, the topic counts as any other (a gap is reported).
7. The simulator waits for the participants it is told of (`lockstep_participants`) from
   the start and for every one that reports; one it waits for is named in its
   diagnostics, one that disappears without leaving pauses it with a diagnostic rather
   than running on without it, and one that leaves (`leaving`) is no longer waited for
   once its last messages were taken.

Acknowledgements would not do instead of counts: with Fast DDS's defaults a reliable
writer learns of them at its heartbeat, every 3 s (measured: 2-3 s per message).

A DDS sequence number names no writer (rclpy gives none per message), so a topic carries
one lockstep writer at a time: a new writer (its numbers start again at 1) takes over the
topic from the one before (`ProgressBook.taken`). Times are integer nanoseconds.
"""
from __future__ import annotations

import bisect
import collections
import dataclasses
from collections.abc import Iterable, Mapping

NS_PER_S = 1_000_000_000
FOREVER_NS = 2 ** 63 - 1


@dataclasses.dataclass(frozen=True)
class Progress:
    """One participant's progress (the LockstepProgress message; module docstring)."""

    node: str
    done_until_ns: int
    counts: Mapping[str, int] = dataclasses.field(default_factory=dict)
    lookahead_ns: int = 0
    clock_owner: bool = False
    leaving: bool = False
    inputs: tuple[str, ...] = ()
    upstream: tuple[str, ...] = ()

    def lists_any(self, topics: Iterable[str]) -> bool:
        return any(topic in self.counts for topic in topics)


@dataclasses.dataclass
class _Writer:
    """What a book knows of one other participant."""

    latest: Progress
    covered: Progress | None = None  # the newest progress whose messages were all taken
    pending: collections.deque = dataclasses.field(default_factory=collections.deque)


class ProgressBook:
    """What one participant knows of the others, and how far it may take itself as done.

    own_node: the participant's fully qualified name (its own progress is ignored).
    inputs: the fully qualified topics it takes in lockstep.
    after_lookahead: it acts on what upstream participants publish only at the times that
        takes effect (the simulator, the controller), so it may run their lookahead ahead.
    volatile_inputs: inputs whose first messages may have been sent before this reader
        matched their writer (module docstring, point 6); the recorder's volatile topics.
    """

    def __init__(self, own_node: str, inputs: Iterable[str], *, after_lookahead: bool = False,
                 volatile_inputs: Iterable[str] = ()):
        self.own_node = own_node
        self.inputs = set(inputs)  # a recorder adds the topics it finds
        self.volatile_inputs = set(volatile_inputs)  # and, of those, the volatile ones
        self.after_lookahead = after_lookahead
        self.clock_owner: str | None = None
        self._writers: dict[str, _Writer] = {}
        self._taken: dict[str, int] = {}
        # The current writer of each input topic, and each writer's (count, done_until).
        self._topic_writer: dict[str, str] = {}
        self._arrivals: dict[tuple[str, str], tuple[list[int], list[int]]] = {}
        self.left: list[str] = []  # participants that left and were forgotten, in order
        self.warnings: list[str] = []

    # -- what comes in ---------------------------------------------------------
    def record(self, progress: Progress) -> None:
        """Another participant's progress (the own one is ignored)."""
        if progress.node == self.own_node:
            return
        if progress.clock_owner:
            self.clock_owner = progress.node
        writer = self._writers.get(progress.node)
        if writer is None:
            writer = self._writers[progress.node] = _Writer(progress)
        writer.latest = progress
        for topic, count in progress.counts.items():
            if topic in self.inputs:
                self._note_arrival(topic, progress.node, count, progress.done_until_ns)
        if progress.lists_any(self.inputs):
            writer.pending.append(progress)
            self._settle(progress.node)
        else:
            writer.covered = progress
            self._forget_if_left(progress.node)

    def taken(self, topic: str, sequence: int) -> None:
        """A message taken on input `topic`, with its DDS publication sequence number.

        A number not above the last one taken is a new writer's first (numbers start at 1
        for each writer): the topic then counts from it.
        """
        last = self._taken.get(topic)
        current = self._topic_writer.get(topic)
        if last is not None and sequence <= last and current is not None \
                and current in self._writers and not self._writers[current].latest.leaving:
            self.warnings.append(
                f'{topic}: a new publisher while {current} still publishes there; lockstep '
                'counts the new one (two at once cannot be told apart)')
        elif last is not None and sequence > last + 1 and current is not None:
            self.warnings.append(
                f'{topic}: {sequence - last - 1} message(s) from {current} never arrived (lost in '
                'transport before the publisher could repeat them): this run is not exact')
        self._taken[topic] = sequence
        for node, writer in list(self._writers.items()):
            if writer.pending and topic in writer.pending[0].counts:
                self._settle(node)

    def forget(self, node: str) -> None:
        """Stop waiting for `node` (it left, or disappeared)."""
        self._writers.pop(node, None)
        for key in [key for key in self._arrivals if key[1] == node]:
            del self._arrivals[key]
        for topic in [topic for topic, writer in self._topic_writer.items() if writer == node]:
            del self._topic_writer[topic]
        if self.clock_owner == node:
            self.clock_owner = None

    # -- what it gives ---------------------------------------------------------
    @property
    def active(self) -> bool:
        """A lockstep clock owner has reported."""
        return self.clock_owner is not None and self.clock_owner in self._writers

    @property
    def participants(self) -> dict[str, Progress]:
        """The latest progress of every other participant it knows."""
        return {node: writer.latest for node, writer in self._writers.items()}

    def upstream(self) -> list[str]:
        """The participants that publish one of its inputs, sorted."""
        return sorted(node for node, writer in self._writers.items()
                      if writer.latest.lists_any(self.inputs))

    def unheard(self, node: str) -> list[str]:
        """The participants publishing one of `node`'s inputs that `node` does not list as
        upstream (it has not heard from them yet; module docstring, point 5)."""
        writer = self._writers.get(node)
        if writer is None:
            return []
        progress = writer.latest
        return sorted(other for other, publisher in self._writers.items()
                      if other != node and other not in progress.upstream
                      and not publisher.latest.leaving and publisher.latest.lists_any(progress.inputs))

    def done_until_ns(self, node: str) -> int | None:
        """How far `node` is done as far as this participant can tell: its newest progress
        whose messages were all taken (plus its lookahead for one that acts after it);
        None before any."""
        writer = self._writers.get(node)
        if writer is None or writer.covered is None:
            return None
        covered = writer.covered
        if covered.leaving:
            return FOREVER_NS
        lookahead = covered.lookahead_ns if (self.after_lookahead
                                             and covered.lists_any(self.inputs)) else 0
        return covered.done_until_ns + lookahead

    def _bounding(self) -> list[str]:
        """The participants that bound the horizon: the upstream ones and the clock owner."""
        return sorted({*self.upstream(), *([self.clock_owner] if self.clock_owner else [])})

    def horizon_ns(self) -> int | None:
        """How far this participant may take itself as done: the least of its upstream
        participants' and the clock owner's progress; None until the clock owner and every
        upstream participant have a progress it could take as true."""
        if not self.active:
            return None
        horizon = FOREVER_NS
        for node in self._bounding():
            done = self.done_until_ns(node)
            if done is None:
                return None
            horizon = min(horizon, done)
        return horizon

    def waiting_for(self) -> tuple[str, int | None] | None:
        """The upstream participant (or clock owner) that bounds the horizon, and how far it
        is done (None: nothing taken as true yet)."""
        if not self.active:
            return None
        worst: tuple[str, int | None] | None = None
        for node in self._bounding():
            done = self.done_until_ns(node)
            if done is None:
                return node, None
            if worst is None or (worst[1] is not None and done < worst[1]):
                worst = (node, done)
        return worst

    def arrival_ns(self, topic: str, sequence: int) -> int | None:
        """When a message without a stamp was sent: just after the progress its current
        writer reported before it (the last with a count below `sequence`); None when that
        is not known (a publisher that does not report)."""
        entry = self._arrivals.get((topic, self._topic_writer.get(topic, '')))
        if entry is None:
            return None
        counts, done_untils = entry
        index = bisect.bisect_left(counts, sequence) - 1
        if index < 0:
            return None
        return done_untils[index] + 1

    # -- bookkeeping -----------------------------------------------------------
    def _covers(self, progress: Progress) -> bool:
        return all(self._taken.get(topic, 0) >= count for topic, count in progress.counts.items()
                   if topic in self.inputs and count > 0
                   and (topic in self._taken or topic not in self.volatile_inputs))

    def _settle(self, node: str) -> None:
        writer = self._writers[node]
        while writer.pending and self._covers(writer.pending[0]):
            writer.covered = writer.pending.popleft()
        self._forget_if_left(node)

    def _forget_if_left(self, node: str) -> None:
        writer = self._writers.get(node)
        if writer is not None and writer.covered is not None and writer.covered.leaving \
                and not writer.pending:
            self.left.append(node)
            self.forget(node)

    def _note_arrival(self, topic: str, node: str, count: int, done_until_ns: int) -> None:
        """Keep (count, done_until) of each publisher of an input; the topic's current writer
        is the one that joined or published there last."""
        counts, done_untils = self._arrivals.setdefault((topic, node), ([], []))
        if not counts or count > counts[-1]:
            counts.append(count)
            done_untils.append(done_until_ns)
            self._topic_writer[topic] = node
        elif count == counts[-1]:
            done_untils[-1] = max(done_untils[-1], done_until_ns)
        if len(counts) > 4096:  # the oldest are long used
            del counts[:1024], done_untils[:1024]


@dataclasses.dataclass(frozen=True)
class Allowance:
    """How far the clock owner may advance, and who bounds it (None: nobody)."""

    until_ns: int
    bound_by: str | None = None
    reason: str = ''


class ClockGate:
    """The clock owner's side: how far simulated time may advance now.

    required: the participants (fully qualified) it waits for from the start.
    inputs: its own input topics (the schedule), taken like any participant's.
    step_ns: its smallest advance; a participant that publishes none of its inputs may be
        behind by at most max(lookahead of its input publishers, step_ns).
    """

    def __init__(self, own_node: str, required: Iterable[str], inputs: Iterable[str],
                 step_ns: int):
        self.book = ProgressBook(own_node, inputs, after_lookahead=True)
        self.required = tuple(dict.fromkeys(required))
        self.step_ns = int(step_ns)
        self.seen: set[str] = set()

    def record(self, progress: Progress) -> None:
        if progress.node != self.book.own_node:
            self.seen.add(progress.node)
        self.book.record(progress)

    def missing(self) -> list[str]:
        """Required participants that have not reported yet."""
        return [node for node in self.required if node not in self.seen]

    def window_ns(self) -> int:
        lookaheads = [self.book.participants[node].lookahead_ns for node in self.book.upstream()]
        return max([self.step_ns, *lookaheads])

    def allowance(self) -> Allowance:
        """The simulated time (ns) it may advance to (module docstring, points 3 and 5)."""
        missing = self.missing()
        if missing:
            return Allowance(-1, missing[0], f'waiting for {missing[0]} to start')
        window = self.window_ns()
        upstream = set(self.book.upstream())
        until, bound_by = FOREVER_NS, None
        for node, progress in sorted(self.book.participants.items()):
            unheard = self.book.unheard(node)
            if unheard:
                return Allowance(-1, node, f'waiting for {node} to hear from {unheard[0]}')
            if node in upstream:
                done = self.book.done_until_ns(node)
                if done is None:
                    return Allowance(-1, node, f'waiting for the first messages of {node}')
            else:
                done = FOREVER_NS if progress.leaving else progress.done_until_ns + window
            if done < until:
                until, bound_by = done, node
        return Allowance(until, bound_by)
