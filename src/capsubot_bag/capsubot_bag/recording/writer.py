"""What the recorder does with the messages it takes (no rclpy): the Intake counts, time-stamps and
queues them, a QueuedBagWriter thread writes them to the bag; every topic has counters of messages
received, written and dropped by reason (DROP_REASONS), and the bag keeps the report of them."""
from __future__ import annotations

import collections
import dataclasses
import json
import struct
import threading
import time
from collections.abc import Callable, Mapping

from .. import rosbag2
from .topics import CLOCK_TOPIC

DROP_REASONS = {
    'missed_in_dds': 'published while the recorder was subscribed but never delivered to it '
                     '(gaps in the publisher sequence numbers: lost in transport, or the '
                     "subscription's history overflowed)",
    'queue_full': "the writer thread's queue was full (max_queue)",
    'no_clock': 'received before the first /clock, and no /clock ever came (simulated time)',
    'not_writable': 'the topic could not be added to the bag (e.g. no schema)',
    'write_failed': 'still waiting to be written when writing the bag failed',
}
"""Why a message that should be in the bag is not; each is counted per topic."""


@dataclasses.dataclass
class TopicCounters:
    """Messages of one topic: received by the recorder, written to the bag, and dropped by reason
    (DROP_REASONS). `max_delay_ns`: the longest time a message waited in the subscription
    (DDS reception to callback) since `take_max_delay()` was last called."""

    topic: str
    type: str
    received: int = 0
    written: int = 0
    missed_in_dds: int = 0
    queue_full: int = 0
    no_clock: int = 0
    not_writable: int = 0
    write_failed: int = 0
    sent_before_matching: int = 0
    """Not a drop: messages the topic's publishers had sent before their first message that
    reached the recorder (before the recording started, or, for a publisher that starts
    later, before DDS discovery had matched it with the recorder: a volatile publisher's
    messages reach only the subscriptions it has matched)."""
    max_delay_ns: int = 0
    best_effort: bool = False
    """The recorder subscribed best effort (a publisher offers only that, e.g. /clock): what
    the transport loses is lost by design; counted in missed_in_dds, reported as expected."""

    @property
    def dropped(self) -> int:
        return (self.missed_in_dds + self.queue_full + self.no_clock + self.not_writable
                + self.write_failed)

    @property
    def expected_losses(self) -> int:
        """Drops a best-effort topic has by design (lost in transport), not a fault."""
        return self.missed_in_dds if self.best_effort else 0

    @property
    def unexpected_drops(self) -> int:
        """Drops a user must know about: all but a best-effort topic's transport losses."""
        return self.dropped - self.expected_losses

    def dropped_by_reason(self) -> dict[str, int]:
        return {reason: getattr(self, reason) for reason in DROP_REASONS}

    def take_max_delay(self) -> int:
        delay, self.max_delay_ns = self.max_delay_ns, 0
        return delay

    def as_dict(self) -> dict:
        return {'topic': self.topic, 'type': self.type, 'received': self.received,
                'written': self.written, 'dropped': self.dropped,
                'dropped_by_reason': self.dropped_by_reason(),
                'sent_before_matching': self.sent_before_matching, 'best_effort': self.best_effort}


class PublisherSequences:
    """Counts the messages of a topic that never reached the subscription, from the publishers'
    sequence numbers (rclpy MessageInfo `publication_sequence_number`: +1 per message a
    publisher sends). Also counts, apart, what each publisher had sent before its first
    message that arrived (`before_first`).

    MessageInfo does not say which publisher sent a message, so with several publishers the
    numbers of several runs interleave: each number extends the run whose last number is the
    largest below it, or starts a new run, and a jump within a run counts the numbers
    skipped. Exact for one publisher (the suite's topics have one each); an estimate with
    several. The first number of a run is not a gap: what a publisher sent before the
    recorder matched it was never meant for the recorder.
    """

    MAX_RUNS = 32
    __slots__ = ('_runs', 'before_first')

    def __init__(self) -> None:
        self._runs: list[int] = []  # last number of each run, most recently extended first
        self.before_first = 0
        """Messages the publishers sent before their first one that reached the subscription
        (the first number of each run, less one)."""

    def missed(self, number: int) -> int:
        """Numbers skipped before `number`; call it for every message, in arrival order."""
        runs = self._runs
        if runs and runs[0] == number - 1:
            runs[0] = number
            return 0
        best = -1
        for index, last in enumerate(runs):
            if last < number and (best < 0 or last > runs[best]):
                best = index
        if best < 0:
            runs.insert(0, number)
            del runs[self.MAX_RUNS:]
            self.before_first += max(0, number - 1)
            return 0
        skipped = number - runs[best] - 1
        del runs[best]
        runs.insert(0, number)
        return skipped


def clock_time_ns(data: bytes) -> int:
    """Time (ns) of a serialized rosgraph_msgs/Clock (CDR: encapsulation, int32 sec, uint32 nanosec)."""
    if len(data) < 12:
        raise ValueError(f'a serialized Clock has at least 12 bytes, got {len(data)}')
    sec, nanosec = struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)
    return sec * 1_000_000_000 + nanosec


class Intake:
    """Counts, time-stamps and queues the messages the recorder takes from its subscriptions.

    The node takes, every poll, whatever each subscription holds, with MessageInfo, and
    passes the lot to `receive`, which handles them in order of DDS reception:
    - log time: the DDS reception time (wall clock); in simulated time the value of the
      latest /clock received before the message (by reception time, so how often the node
      polls does not matter). Messages received before the first /clock are held and written
      with that first clock's time ('hold and stamp at the first clock': no message has a
      time before the first /clock, and none is lost for want of one); if no /clock ever
      comes they count as dropped (no_clock) at close;
    - publish time: the publisher's source timestamp;
    - gaps in the publication sequence numbers count as missed_in_dds (PublisherSequences);
      each message keeps its number in the bag (the MCAP message's `sequence`), so the
      analysis can tell where in a stream a message is missing;
    - `delay` of a topic: the longest wait between DDS reception and the take.
    """

    def __init__(self, writer: QueuedBagWriter, simulated: bool = False):
        self.writer = writer
        self.simulated = bool(simulated)
        self.now_ns: int | None = None
        """Simulated time (ns): the latest /clock taken; None before the first."""
        self.first_clock_ns: int | None = None
        self.stamped_at_first_clock = 0
        self._held: list[tuple[TopicCounters, int, bytes, int]] = []
        self._sequences: dict[str, PublisherSequences] = {}
        writer.intake = self

    def receive(self, taken: list[tuple[TopicCounters, bytes, Mapping]], now_ns: int) -> None:
        """Handle messages taken at wall time `now_ns`: (counters, serialized message, MessageInfo),
        in the order they were taken (DDS delivers a reliable publisher's messages in its
        order, a sample re-sent after a loss included; its reception time is later than its
        successors', so the numbers are counted before the messages are put in reception order)."""
        sequences = self._sequences
        for counters, _, info in taken:
            counters.received += 1
            number = info['publication_sequence_number']
            if number is not None:
                runs = sequences.get(counters.topic)
                if runs is None:
                    runs = sequences[counters.topic] = PublisherSequences()
                skipped = runs.missed(number)
                if skipped:
                    counters.missed_in_dds += skipped
                counters.sent_before_matching = runs.before_first
        if len(taken) > 1:
            taken.sort(key=_reception_time)
        writer = self.writer
        queue = writer._queue
        limit = writer.max_queue
        simulated = self.simulated
        for counters, data, info in taken:
            number = info['publication_sequence_number'] or 0
            received = info['received_timestamp'] or now_ns
            if now_ns - received > counters.max_delay_ns:
                counters.max_delay_ns = now_ns - received
            published = info['source_timestamp'] or received
            if not simulated:
                log_time = received
            else:
                if counters.topic == CLOCK_TOPIC:
                    self._set_clock(data)
                log_time = self.now_ns
                if log_time is None:
                    if len(queue) + len(self._held) < limit:
                        self._held.append((counters, published, data, number))
                    else:
                        counters.queue_full += 1
                    continue
            if len(queue) < limit:
                queue.append((counters, log_time, published, data, number))
            else:
                counters.queue_full += 1

    def _set_clock(self, data: bytes) -> None:
        try:
            clock = clock_time_ns(data)
        except ValueError:
            return
        if self.now_ns is None:
            self.first_clock_ns = clock
            self.stamped_at_first_clock = len(self._held)
            queue = self.writer._queue
            for counters, published, held, number in self._held:
                if len(queue) < self.writer.max_queue:
                    queue.append((counters, clock, published, held, number))
                else:
                    counters.queue_full += 1
            self._held = []
        self.now_ns = clock

    def drop_held(self) -> None:
        """Count what still waits for a first /clock as dropped (no_clock)."""
        for counters, *_ in self._held:
            counters.no_clock += 1
        self._held = []

    @property
    def held(self) -> int:
        return len(self._held)


DEFAULT_FLUSH_INTERVAL = 0.1
"""Seconds between puts on disk (chunk closed, written, fsynced) when chunks do not fill."""
RECORDING_REPORT_KEY = 'capsubot_recording_report'
"""custom_data key of the recorder's report: JSON with per-topic received, written, dropped
(and reasons), totals, the log-time clock and, in simulated time, the first /clock."""


def _reception_time(item) -> int:
    return item[2]['received_timestamp']


class QueuedBagWriter:
    """A BagWriter fed from any thread through a queue and written by its own thread.

    max_queue: messages the queue holds (with those held for the first /clock) before new
        ones are dropped (and counted).
    flush_interval: seconds after which the chunk in progress is closed, handed to the OS
        and fsynced even if not full, bounding what a hard kill or a power loss can take
        (0: only full chunks, no fsync until close).
    """

    _IDLE_WAIT_S = 0.01
    """Seconds the writer thread sleeps when the queue is empty (it then writes what came meanwhile)."""

    def __init__(self, bag: rosbag2.BagWriter, *, max_queue: int = 100_000,
                 flush_interval: float = 0.0, clock: Callable[[], float] = time.monotonic):
        if int(max_queue) < 1:
            raise ValueError(f'max_queue {max_queue} must be >= 1 message')
        if not float(flush_interval) >= 0.0:
            raise ValueError(f'flush_interval {flush_interval} must be >= 0 s (0: off)')
        self.bag = bag
        self.max_queue = int(max_queue)
        self.flush_interval = float(flush_interval)
        self.counters: dict[str, TopicCounters] = {}
        self.error: BaseException | None = None
        self.topic_errors: dict[str, str] = {}
        """Topics that cannot be written (e.g. no schema), with the reason; their messages count as dropped."""
        self.flushes = 0
        self.longest_flush_s = 0.0
        self._clock = clock
        self._queue: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='bag_writer', daemon=True)
        self._closed = False
        self.intake: Intake | None = None
        """The Intake feeding this writer, if any (its clock goes into the report)."""

    def start(self) -> QueuedBagWriter:
        if not self.bag.is_open:
            self.bag.open()
        self._thread.start()
        return self

    def add_topic(self, topic: rosbag2.TopicMetadata, definition: str | None = None) -> TopicCounters:
        """Declare a topic (its messages may be put right after); returns its counters."""
        if topic.name in self.counters:
            raise ValueError(f'topic {topic.name} already added')
        counters = TopicCounters(topic.name, topic.type)
        self.counters[topic.name] = counters
        self._queue.append((None, topic, definition, None, 0))
        return counters

    def put(self, counters: TopicCounters, log_time: int, data: bytes,
            publish_time: int | None = None, sequence: int = 0) -> None:
        """Queue one message (times in ns, the publisher's sequence number or 0); counts it
        dropped if the queue is full."""
        counters.received += 1
        if len(self._queue) < self.max_queue:
            self._queue.append((counters, log_time, log_time if publish_time is None else publish_time,
                                data, sequence))
        else:
            counters.queue_full += 1

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> dict:
        """Write everything queued, close the bag; returns its metadata (idempotent).

        Messages still held for a first /clock that never came are counted as no_clock drops.
        """
        if not self._closed:
            self._closed = True
            if self.intake is not None:
                self.intake.drop_held()
            self._stop.set()
            if self._thread.is_alive():
                self._thread.join()
            if self.error is None:
                self.bag.custom_data.update(self.custom_data())
                self.bag.close()
            else:
                self._drop_queued()
        return self.bag.metadata()

    def totals(self) -> dict:
        counters = self.counters.values()
        return {
            'received': sum(c.received for c in counters),
            'written': sum(c.written for c in counters),
            'dropped': sum(c.dropped for c in counters),
        }

    def report(self) -> dict:
        """Per topic and in total: received, written, dropped (with reasons)."""
        return {'topics': [c.as_dict() for c in self.counters.values()], 'totals': self.totals()}

    def custom_data(self) -> dict[str, str]:
        """What goes into the bag's custom_data (metadata.yaml): the drop report as JSON."""
        report = self.report()
        intake = self.intake
        simulated = intake is not None and intake.simulated
        report['log_time'] = 'simulated' if simulated else 'wall'
        if simulated and intake is not None:
            report['first_clock_ns'] = intake.first_clock_ns
            report['stamped_at_first_clock'] = intake.stamped_at_first_clock
        return {RECORDING_REPORT_KEY: json.dumps(report, separators=(',', ':'))}

    def _run(self) -> None:
        queue = self._queue
        bag = self.bag
        failed: set[str] = set()
        last_flush = self._clock()
        try:
            while True:
                try:
                    counters, stamp, published, data, sequence = queue.popleft()
                except IndexError:
                    if self._stop.is_set():
                        break
                    if self.flush_interval and self._clock() - last_flush >= self.flush_interval:
                        self._flush()
                        last_flush = self._clock()
                    time.sleep(self._IDLE_WAIT_S)
                    continue
                if counters is None:
                    topic, definition = stamp, published
                    try:
                        bag.add_topic(topic, definition)
                    except (LookupError, ValueError, rosbag2.BagError) as error:
                        failed.add(topic.name)
                        self.topic_errors[topic.name] = str(error)
                    continue
                if counters.topic in failed:
                    counters.not_writable += 1
                    continue
                bag.write(counters.topic, data, stamp, published, sequence)
                counters.written += 1
                if self.flush_interval and self._clock() - last_flush >= self.flush_interval:
                    self._flush()
                    last_flush = self._clock()
        except BaseException as error:  # disk full, ...: keep the reason, stop writing
            self.error = error
            self._drop_queued()

    def _flush(self) -> None:
        started = self._clock()
        self.bag.flush()
        self.flushes += 1
        self.longest_flush_s = max(self.longest_flush_s, self._clock() - started)

    def _drop_queued(self) -> None:
        while True:
            try:
                counters, *_ = self._queue.popleft()
            except IndexError:
                return
            if counters is not None:
                counters.write_failed += 1
