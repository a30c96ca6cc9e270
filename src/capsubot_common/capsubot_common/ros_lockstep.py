"""rclpy side of lockstep simulated time (capsubot_common.lockstep): the progress topic,
counted outputs, counted inputs, and participants that disappear from the graph.

`LockstepLink` is what a node needs to take part: its own progress out (with the counts of
what it published through `count`, its inputs and the upstream participants it has heard
from, reported again when it hears from one more), the others' in (into a `ProgressBook`,
or a callback), and `taken` for each message it takes on an input (with rclpy's
MessageInfo, whose publication sequence number is the count). A node in simulated time creates one and
behaves as before until a lockstep clock owner reports (`running`); from then on
`advance()` hands its `act(horizon)` the simulated time it may go to and reports the
progress `act` returns. Nodes not in simulated time never create one.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from capsubot_msgs.msg import LockstepProgress

from . import names, ros_topics, topics
from .lockstep import NS_PER_S, Progress, ProgressBook

#: A participant seen on the graph and then missing from it for this long (wall s) has
#: disappeared.
VANISHED_AFTER_S = 2.0


def progress_from_message(message: LockstepProgress) -> Progress:
    return Progress(
        node=message.node,
        done_until_ns=message.done_until.sec * NS_PER_S + message.done_until.nanosec,
        counts=dict(zip(message.topics, (int(c) for c in message.counts), strict=True)),
        lookahead_ns=message.lookahead.sec * NS_PER_S + message.lookahead.nanosec,
        clock_owner=message.clock_owner, leaving=message.leaving,
        inputs=tuple(message.inputs), upstream=tuple(message.upstream))


def progress_message(progress: Progress) -> LockstepProgress:
    message = LockstepProgress(node=progress.node, clock_owner=progress.clock_owner,
                               leaving=progress.leaving)
    message.done_until.sec, message.done_until.nanosec = divmod(max(0, progress.done_until_ns),
                                                                NS_PER_S)
    message.lookahead.sec, message.lookahead.nanosec = divmod(progress.lookahead_ns, NS_PER_S)
    message.topics = list(progress.counts)
    message.counts = [int(count) for count in progress.counts.values()]
    message.inputs = list(progress.inputs)
    message.upstream = list(progress.upstream)
    return message


def waiting(subscription) -> list:
    """The (message, MessageInfo) pairs `subscription` holds now, taken: in a callback, the
    ones that arrived with the one it got, so a burst costs one executor turn."""
    taken = []
    handle = subscription.handle
    with handle:
        while (item := handle.take_message(subscription.msg_type, subscription.raw)) is not None:
            taken.append(item)
    return taken


def sequence_number(info) -> int:
    """The DDS publication sequence number of a taken message (rclpy's MessageInfo)."""
    return int(info['publication_sequence_number'])


class LockstepLink:
    """One node's part in lockstep (module docstring).

    inputs / outputs: fully qualified topics it takes / publishes in lockstep.
    lookahead_s: what it publishes takes effect this much after the stamps that caused it.
    after_lookahead: it acts on its inputs at the times they take effect (ProgressBook).
    on_start(start_ns): called once, when lockstep begins (at the clock owner's time).
    act(horizon_ns) -> done_until_ns: acts on everything up to the horizon (`advance`).
    on_progress: called with each other participant's Progress after the book took it (in
        the executor's thread); `book=False` for the clock owner, which keeps its own.
    """

    def __init__(self, node, inputs: Iterable[str] = (), outputs: Iterable[str] = (), *,
                 lookahead_s: float = 0.0, after_lookahead: bool = False,
                 on_start: Callable[[int], None] | None = None,
                 act: Callable[[int], int] | None = None,
                 clock_owner: bool = False, on_progress: Callable[[Progress], None] | None = None,
                 book: bool = True, callback_group=None):
        self.node = node
        self.name = node.get_fully_qualified_name()
        self.clock_owner = clock_owner
        self.lookahead_ns = int(round(lookahead_s * NS_PER_S))
        self.counts = dict.fromkeys(outputs, 0)
        self.book = ProgressBook(self.name, inputs, after_lookahead=after_lookahead) if book else None
        self._on_progress = on_progress
        self._on_start = on_start
        self._act = act
        self.started = False
        self._last: Progress | None = None
        self._graph = GraphWatch(node)
        self._publisher = ros_topics.publisher(node, topics.LOCKSTEP_PROGRESS)
        self.subscription = ros_topics.subscription(node, topics.LOCKSTEP_PROGRESS, self._received,
                                                    callback_group=callback_group)

    @property
    def active(self) -> bool:
        """A lockstep clock owner has reported (always for the clock owner itself)."""
        return self.clock_owner or (self.book is not None and self.book.active)

    @property
    def running(self) -> bool:
        """True in lockstep; the first time, on_start(the clock owner's time) is called."""
        if not self.active:
            return False
        if not self.started and self.book is not None:
            self.started = True
            if self._on_start is not None:
                self._on_start(self.book.participants[self.book.clock_owner].done_until_ns)
        return True

    def advance(self) -> None:
        """In lockstep: act up to the horizon when it moved, report the progress act gives,
        log what the book warns of, forget participants gone from the graph."""
        if self._act is None or not self.running:
            return
        book = self.book
        for node in self.vanished(list(book.participants)):
            book.forget(node)
            self.node.get_logger().error(f'lockstep: {node} disappeared without leaving; no '
                                         'longer waiting for it')
        horizon = book.horizon_ns()
        last = self._last
        if horizon is None or (last is not None and horizon <= last.done_until_ns):
            if last is not None and last.upstream != tuple(book.upstream()):
                self.report(last.done_until_ns)  # heard from a new upstream participant
            return
        done = self._act(horizon)
        while book.warnings:
            self.node.get_logger().warning(f'lockstep: {book.warnings.pop(0)}')
        self.report(done)

    def _received(self, message: LockstepProgress) -> None:
        progress = progress_from_message(message)
        if progress.node == self.name:
            return
        if self.book is not None:
            self.book.record(progress)
        if self._on_progress is not None:
            self._on_progress(progress)
        self.advance()

    def take_pending(self) -> int:
        """Take the progress messages waiting (for a node whose callback group never runs its
        subscriptions, the recorder); how many."""
        taken = 0
        handle = self.subscription.handle
        with handle:
            while (item := handle.take_message(LockstepProgress, False)) is not None:
                self._received(item[0])
                taken += 1
        return taken

    def count(self, topic: str, messages: int = 1) -> None:
        """`messages` published on output `topic` (before the progress that covers them)."""
        self.counts[topic] += messages

    def taken(self, topic: str, info) -> None:
        """A message taken on input `topic` (rclpy MessageInfo of its callback)."""
        if self.book is not None:
            self.book.taken(topic, sequence_number(info))

    def report(self, done_until_ns: int, leaving: bool = False) -> bool:
        """Publish this node's progress if it changed; True when published."""
        book = self.book
        progress = Progress(self.name, int(done_until_ns), dict(self.counts), self.lookahead_ns,
                            self.clock_owner, leaving,
                            inputs=tuple(sorted(book.inputs)) if book is not None else (),
                            upstream=tuple(book.upstream()) if book is not None else ())
        if progress == self._last:
            return False
        self._publisher.publish(progress_message(progress))
        self._last = progress
        return True

    @property
    def reported_ns(self) -> int | None:
        """The done_until of the last progress published, None before the first."""
        return None if self._last is None else self._last.done_until_ns

    def vanished(self, names: Iterable[str]) -> list[str]:
        """Of these participants, those that have disappeared from the graph (checked at most
        once a second; see GraphWatch)."""
        return self._graph.vanished(names)


class GraphWatch:
    """Which reported participants are gone from the ROS graph (checked at most every 1 s).

    Only a node that was seen on the graph and then missing for VANISHED_AFTER_S counts: DDS
    discovery of a node can take seconds on a busy machine, longer than its first progress.
    """

    def __init__(self, node):
        self.node = node
        self._seen: set[str] = set()
        self._missing_since: dict[str, float] = {}
        self._next_check = 0.0

    def vanished(self, names: Iterable[str]) -> list[str]:
        now = time.monotonic()
        if now < self._next_check:
            return []
        self._next_check = now + 1.0
        present = {(namespace.rstrip('/') + '/' + name) for name, namespace
                   in self.node.get_node_names_and_namespaces()}
        gone = []
        for name in names:
            if name in present:
                self._seen.add(name)
                self._missing_since.pop(name, None)
                continue
            if name not in self._seen:
                continue
            since = self._missing_since.setdefault(name, now)
            if now - since >= VANISHED_AFTER_S:
                gone.append(name)
                self._missing_since.pop(name, None)
                self._seen.discard(name)
        return gone


JOIN_MARGIN_NS = 1_000_000_000
"""Simulated ns between the time a tool joins lockstep and its first send instant."""
CATCH_UP_S = 10.0
"""Longest wall wait (s) for the clock owner's newest progress when a tool joins."""
AT_ZERO_SETTLE_S = 0.5
"""Wall seconds a joining tool sees the clock owner at 0 with no /clock before it takes the clock
for one that waits for it at 0: the progress topic's history arrives oldest first, and its
first entry says 0 also of a clock that runs (a drive that took it began 13 s in the past and
sent 10 s of its profile at once)."""


class LockstepCommander:
    """A command-line tool's part in lockstep (`capsubot drive`): it sends on a grid of
    simulated time, promising the instant before each send, so the clock runs on up to it
    without waiting for the tool, and each message is taken at its instant (ProgressBook.
    arrival_ns); it leaves with its last message. `spin(seconds)` serves its node.
    """

    def __init__(self, node, outputs: Iterable[str], spin: Callable[[float], None], stop):
        self.link = LockstepLink(node, outputs=outputs)
        self._spin = spin
        self._stop = stop
        self.sent_until_ns = -1

    @property
    def active(self) -> bool:
        return self.link.active

    def owner_on_graph(self) -> bool:
        """A node that publishes /clock also publishes lockstep progress: a lockstep clock
        owner whose progress has not arrived yet."""
        node = self.link.node

        def publishers(topic: str) -> set[tuple[str, str]]:
            return {(info.node_namespace, info.node_name)
                    for info in node.get_publishers_info_by_topic(topic)}
        return bool(publishers(names.CLOCK) & publishers(names.LOCKSTEP_PROGRESS))

    def now_ns(self) -> int:
        """The clock owner's progress: the simulated time reached (ns)."""
        book = self.link.book
        return book.participants[book.clock_owner].done_until_ns

    def begin(self, interval_ns: int) -> int:
        """The first send instant, promised as the next output: the next multiple of
        `interval_ns` at least JOIN_MARGIN_NS after the simulated time now (once the clock
        owner's latest progress is known), so that the clock, which runs on without a tool
        that was not waited for from the start, has not passed it when the promise arrives."""
        self._catch_up()
        self._wait_matched()
        first = ((self.now_ns() + JOIN_MARGIN_NS) // interval_ns + 1) * interval_ns
        self.link.report(first - 1)
        return first

    def _wait_matched(self, timeout_s: float = CATCH_UP_S) -> None:
        """Serve the node until each of its output publishers has matched every subscription
        the graph shows on its topic: a reliable volatile message reaches only the readers
        already matched, and a lockstep reader that counts on a message which never comes
        waits for it (and the clock with it) until a later one arrives."""
        node = self.link.node
        outputs = [p for p in node.publishers if p.topic_name in self.link.counts]
        deadline = time.monotonic() + timeout_s
        while not self._stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= len(node.get_subscriptions_info_by_topic(p.topic_name))
                   for p in outputs):
                return
            self._spin(0.01)

    def _catch_up(self, timeout_s: float = CATCH_UP_S) -> None:
        """Serve the node until the book holds the clock owner's newest progress: a tool that
        joins late first gets the history the progress topic keeps (transient local), oldest
        first, while /clock, published with each progress, carries the newest."""
        clock = self.link.node.get_clock()
        deadline = time.monotonic() + timeout_s
        at_zero_since: float | None = None
        while not self._stop.is_set() and time.monotonic() < deadline:
            clock_ns = clock.now().nanoseconds
            known_ns = self.now_ns()
            if clock_ns > 0 and known_ns >= clock_ns:
                return
            if clock_ns == 0 and known_ns == 0:  # waited for at 0, or the history's oldest entry
                now = time.monotonic()
                at_zero_since = now if at_zero_since is None else at_zero_since
                if now - at_zero_since >= AT_ZERO_SETTLE_S:
                    return
            else:
                at_zero_since = None
            self._spin(0.01)

    def wait_until(self, t_ns: int) -> bool:
        """Serve the node until simulated time reaches t_ns; False when stopped first."""
        while not self._stop.is_set() and self.active and self.now_ns() < t_ns:
            self._spin(0.01)
        return self.active and self.now_ns() >= t_ns

    def sent(self, topic: str, at_ns: int, next_ns: int) -> None:
        """A message was published on `topic` at `at_ns`; the next comes no earlier than
        `next_ns`."""
        self.link.count(topic)
        self.sent_until_ns = at_ns
        self.link.report(next_ns - 1)

    def leave(self, timeout_s: float) -> bool:
        """The last progress; then wait (at most timeout_s) until every other participant is
        done past the last message, so each has taken it. True when all had."""
        last = self.sent_until_ns
        self.link.report(max(last, 0), leaving=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            others = [p for p in self.link.book.participants.values() if not p.leaving]
            if all(p.done_until_ns >= last for p in others):
                return True
            self._spin(0.01)
        return False
