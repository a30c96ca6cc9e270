"""The `recorder` node: records topics to a rosbag2 MCAP bag, as `ros2 bag record -s mcap`.

Topics: the `declared_topics` (name, type and the publishers' QoS, e.g. the suite's
topics from `capsubot up`'s node plan) are subscribed to at start, before any publisher
exists, so nothing they publish is missed; besides, every `discovery_interval` seconds
it looks for further topics that match its selection (all, or `topics` + `regex`, minus
`exclude`; /clock always with use_sim_time) and have a publisher, and subscribes with a
QoS every publisher serves (best effort if one is, transient local if all are). A
publisher that appears later with a QoS the subscription cannot serve (best effort to a
reliable subscription, volatile to a transient-local one) is reported, as rosbag2 does.

Subscriptions are raw (CDR bytes, never deserialised), with history depth
recording.SUBSCRIPTION_DEPTH (10 s of the 1 kHz state held by DDS if the recorder's
thread does not run), and are not served by an executor: every POLL_INTERVAL_S the node
takes whatever each holds, with MessageInfo (Recorder.take), and hands it to the intake
(recording.Intake): log time = DDS reception time, publish time = the publisher's source
timestamp, gaps in the publication sequence numbers = messages that never arrived. A
writer thread writes the bag (recording.QueuedBagWriter) and puts it on disk (fsync)
at least every `flush_interval`. Measured (bench/bench_recorder.py, README): this takes
half the CPU per message of rclpy's EventsExecutor with callbacks, which at 1 kHz woke
the process for every message; the executor only serves the node's parameter services.
(Callbacks with MessageInfo are no option with that executor either: rclpy 7.1.5's
EventsExecutor calls a two-argument callback with one argument, the (message, info)
pair, which fails as "SystemError: null argument to internal routine"; the
SingleThreadedExecutor calls it right.)

Simulated time (use_sim_time): log time is the latest /clock the recorder received
before the message (by DDS reception time); messages received before the first /clock
are held and written with its time, so no message has a time before the first /clock
(recording.Intake). rclpy's own /clock subscription (its time source) is removed: the
recorder keeps simulated time itself.

Drops are counted per topic and reason (recording.DROP_REASONS) and reported in the
log (as they happen and at the end), on /diagnostics (every second, status
'capsubot_bag: recorder') and in the bag (metadata.yaml custom_data
'capsubot_recording_report', JSON). What a best-effort topic (/clock) loses in transport
is lost by design: it is counted and reported once at the end, not warned about.

On SIGINT/SIGTERM it takes what DDS still holds, stops subscribing, writes what is
queued, closes the bag whole (summary, metadata.yaml) and logs what each topic received,
wrote and dropped; further signals (a second Ctrl-C, a launcher's SIGINT after the
terminal's, SIGTERM) are ignored while it closes. Parameters (recorder_parameters.py) are
read at start; capsubot_common.node_main runs the node.
"""
from __future__ import annotations

import datetime
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter

from capsubot_common import ros_topics, topics
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import LockstepLink, sequence_number
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change, read_at_start
from capsubot_common.signals import write_to_stderr

from . import recording, rosbag2, schemas
from .recorder_parameters import PARAMETERS
from .ros_interop import message_class, qos_from_dict, qos_to_dict, type_hash_text

POLL_INTERVAL_S = 0.02
"""Seconds between takes from the subscriptions (DDS holds the messages meanwhile, and their
log time is their DDS reception time, so polling changes no time stamp)."""
LOCKSTEP_POLL_INTERVAL_S = 0.002
"""... in lockstep simulated time, where the simulator waits for the recorder's progress."""
SERVICE_INTERVAL_S = 0.1
"""Seconds between turns of the executor, which serves the node's parameter services."""
DIAGNOSTICS_PERIOD_S = 1.0
DIAGNOSTIC_NAME = 'capsubot_bag: recorder'


def default_bag_name(now: datetime.datetime | None = None) -> str:
    """rosbag2's default bag name, e.g. rosbag2_2024_05_23-14_02_11."""
    return (now or datetime.datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class _Polled(CallbackGroup):
    """The recorder's subscriptions: taken by its own poll loop (Recorder.take), never by an executor."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def _taken_by_poll(_message) -> None:
    """Callback of the recorder's subscriptions; never called (Recorder.take takes the messages)."""


class Recorder(Node):
    """Subscribes to the declared and the discovered topics and writes every message to the bag."""

    def __init__(self, argv: list[str], parameter_overrides: list[Parameter] = ()):
        super().__init__('recorder', parameter_overrides=list(parameter_overrides))
        value = declare_parameters(self, PARAMETERS, argv=argv, overrides=parameter_overrides)
        on_parameter_change(self, PARAMETERS, read_at_start(
            PARAMETERS, 'restart the recorder to change it', also=('use_sim_time',)))
        selected = [t for t in (value['topics'] or []) if t.strip()]
        declared = recording.parse_declared_topics(value['declared_topics'] or [], self.get_namespace())
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        if use_sim_time and recording.CLOCK_TOPIC not in {d.name for d in declared}:
            declared.append(recording.CLOCK_DECLARATION)
        self.selection = recording.TopicSelection(
            selected, value['regex'], value['exclude'],
            always=[recording.CLOCK_TOPIC] if use_sim_time else [], namespace=self.get_namespace())
        output = value['output'] or default_bag_name()
        bag = rosbag2.BagWriter(output, chunk_size=value['storage_chunk_size'],
                                max_bag_size=value['max_bag_size'],
                                max_bag_duration=value['max_bag_duration'])
        self.writer = recording.QueuedBagWriter(bag, max_queue=value['max_queue'],
                                                flush_interval=value['flush_interval']).start()
        self._subscriptions_by_topic: dict = {}
        self._polled = _Polled()
        self._taken: list[tuple] = []  # (subscription, counters) of each recorded topic
        self._intake = recording.Intake(self.writer, simulated=use_sim_time)
        # With use_sim_time rclpy's time source subscribes to /clock for the node's clock. The
        # recorder keeps simulated time from its own /clock subscription (the Intake), by DDS
        # reception time; a second subscription would only cost CPU at the /clock rate.
        for subscription in list(self.subscriptions):
            self.destroy_subscription(subscription)
        self.discovery_interval = float(value['discovery_interval'])
        self._subscription_qos: dict[str, dict] = {}
        self._skipped: set[str] = set()
        self._reported_errors: set[str] = set()
        self._incompatible: set[tuple] = set()
        self._logged_drops: dict[str, int] = {}
        self._closed = False
        self._diagnostics = ros_topics.publisher(self, topics.DIAGNOSTICS_TOPIC)
        # Lockstep simulated time: the recorder reports how far it has taken everything, so the
        # simulator never runs further ahead of it than it can hold (capsubot_common.lockstep).
        self.lockstep = (LockstepLink(self, act=lambda horizon_ns: horizon_ns,
                                      callback_group=self._polled)
                         if use_sim_time else None)
        self.get_logger().info(
            f'recording to {bag.path} ({"all topics" if self.selection.records_all else "selected topics"}'
            f'{", log time = simulated time (held until the first /clock)" if use_sim_time else ""}'
            f'; on disk every {value["flush_interval"]:g} s)')
        for topic in declared:
            self._subscribe_declared(topic)
        self._discover()

    # -- subscriptions ----------------------------------------------------------
    def _subscribe_declared(self, topic: recording.DeclaredTopic) -> None:
        if not self.selection.matches(topic.name):
            return
        self._subscribe(topic.name, topic.type, [topic.offered_qos()], '')

    def _discover(self) -> None:
        """Subscribe to new matching topics that have a publisher."""
        if self.writer.error is not None:
            raise rosbag2.BagError(f'writing {self.writer.bag.path} failed: {self.writer.error!r}')
        for name, error in self.writer.topic_errors.items():
            if name not in self._reported_errors:
                self._reported_errors.add(name)
                self.get_logger().error(f'{name} cannot be recorded: {error}')
        for name, types in self.get_topic_names_and_types():
            if name in self._subscriptions_by_topic or name in self._skipped:
                continue
            if not self.selection.matches(name):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warn(f'{name} has several types {types}; recording {type_name}')
            offered = [qos_to_dict(info.qos_profile) for info in publishers]
            type_hash = next((type_hash_text(info.topic_type_hash) for info in publishers
                              if type_hash_text(info.topic_type_hash)), '')
            self._subscribe(name, type_name, offered, type_hash)

    def _subscribe(self, name: str, type_name: str, offered: list[dict], type_hash: str) -> None:
        try:
            msg_class = message_class(type_name)
            definition = schemas.message_definition(type_name)
        except (ImportError, AttributeError, LookupError, ValueError) as error:
            self._skipped.add(name)
            self.get_logger().warn(f'not recording {name}: type {type_name} is not installed ({error})')
            return
        counters = self.writer.add_topic(
            rosbag2.TopicMetadata(name, type_name, offered, type_hash or schemas.type_hash(type_name) or ''),
            definition)
        qos = recording.subscription_qos(offered)
        counters.best_effort = qos['reliability'] == 'best_effort'
        subscription = self.create_subscription(msg_class, name, _taken_by_poll, qos_from_dict(qos),
                                                raw=True, callback_group=self._polled)
        self._subscriptions_by_topic[name] = subscription
        self._taken.append((subscription, counters))
        if self.lockstep is not None:
            self.lockstep.book.inputs.add(name)
            if qos['durability'] == 'volatile':
                self.lockstep.book.volatile_inputs.add(name)
        self._subscription_qos[name] = qos
        self.get_logger().info(f'subscribed to {name} [{type_name}] ({qos["reliability"]}, '
                               f'{qos["durability"]})')

    # -- taking messages -------------------------------------------------------
    def take(self) -> int:
        """Take everything the subscriptions hold (with MessageInfo) and hand it to the intake."""
        taken = []
        append = taken.append
        for subscription, counters in self._taken:
            with subscription.handle:
                take_message = subscription.handle.take_message
                message_type = subscription.msg_type
                while (item := take_message(message_type, True)) is not None:
                    append((counters, item[0], item[1]))
        if taken:
            self._intake.receive(taken, time.time_ns())
        if self.lockstep is not None:
            book = self.lockstep.book
            for counters, _, info in taken:
                book.taken(counters.topic, sequence_number(info))
            self.lockstep.take_pending()
            self.lockstep.advance()
        return len(taken)

    def spin(self, executor, stop) -> None:
        """Until `stop` is set: take messages every POLL_INTERVAL_S, look for new topics every
        discovery_interval, report every DIAGNOSTICS_PERIOD_S, and let the executor serve the
        node's services (parameters) every SERVICE_INTERVAL_S (one executor turn costs about
        0.4 ms of CPU, more than taking a thousand messages)."""
        next_discovery = next_report = next_service = time.monotonic()
        while not stop.is_set() and self.context.ok():
            self.take()
            now = time.monotonic()
            if now >= next_discovery:
                self._discover()
                next_discovery = now + self.discovery_interval
            if now >= next_report:
                self._report_progress()
                next_report = now + DIAGNOSTICS_PERIOD_S
            if now >= next_service:
                executor.spin_once(timeout_sec=0.0)
                next_service = now + SERVICE_INTERVAL_S
            stop.wait(LOCKSTEP_POLL_INTERVAL_S if self.lockstep is not None and self.lockstep.running
                      else POLL_INTERVAL_S)

    def _check_publishers(self) -> None:
        """Report publishers whose QoS the subscription cannot serve (their messages are not recorded)."""
        for name, qos in self._subscription_qos.items():
            for info in self.get_publishers_info_by_topic(name):
                offered = qos_to_dict(info.qos_profile)
                reason = recording.incompatibility(offered, qos)
                key = (name, info.node_namespace, info.node_name, reason)
                if reason and key not in self._incompatible:
                    self._incompatible.add(key)
                    node = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                    self.get_logger().warn(
                        f'{name}: publisher {node} offers {reason}; the recorder subscribed '
                        f'{qos["reliability"]} {qos["durability"]}: its messages are NOT recorded')

    # -- reporting ---------------------------------------------------------------
    def _report_progress(self) -> None:
        """Log new drops (not a best-effort topic's transport losses: expected, reported at the
        end), check publishers' QoS, publish the recorder's diagnostics."""
        self._check_publishers()
        logger = self.get_logger()
        for counters in self.writer.counters.values():
            before = self._logged_drops.get(counters.topic, 0)
            if counters.unexpected_drops > before:
                self._logged_drops[counters.topic] = counters.unexpected_drops
                reasons = ', '.join(f'{reason} {n}' for reason, n in counters.dropped_by_reason().items() if n)
                logger.warn(f'{counters.topic}: {counters.unexpected_drops - before} messages dropped in '
                            f'the last {DIAGNOSTICS_PERIOD_S:g} s; {counters.unexpected_drops} so far '
                            f'({reasons})')
        self._diagnostics.publish(self._diagnostic_array())

    def _diagnostic_array(self) -> DiagnosticArray:
        totals = self.writer.totals()
        values = [KeyValue(key='bag', value=str(self.writer.bag.path)),
                  KeyValue(key='queued', value=str(self.writer.queued)),
                  KeyValue(key='received', value=str(totals['received'])),
                  KeyValue(key='written', value=str(totals['written'])),
                  KeyValue(key='dropped', value=str(totals['dropped'])),
                  KeyValue(key='incompatible publishers', value=str(len(self._incompatible)))]
        for counters in self.writer.counters.values():
            topic = counters.topic
            values += [KeyValue(key=f'{topic} received', value=str(counters.received)),
                       KeyValue(key=f'{topic} written', value=str(counters.written)),
                       KeyValue(key=f'{topic} dropped', value=str(counters.dropped)),
                       KeyValue(key=f'{topic} best effort', value=str(counters.best_effort)),
                       KeyValue(key=f'{topic} sent before matching', value=str(counters.sent_before_matching)),
                       KeyValue(key=f'{topic} longest wait ms',
                                value=f'{counters.take_max_delay() / 1e6:.1f}')]
            values += [KeyValue(key=f'{topic} dropped {reason}', value=str(n))
                       for reason, n in counters.dropped_by_reason().items() if n]
        unexpected = self._unexpected_drops()
        if self.writer.error is not None:
            level, message = DiagnosticStatus.ERROR, f'writing the bag failed: {self.writer.error!r}'
        elif unexpected or self._incompatible:
            level = DiagnosticStatus.WARN
            message = (f'dropped {unexpected} of {totals["received"] + self._missed()} messages'
                       + (f'; {len(self._incompatible)} publishers not recorded (QoS)' if self._incompatible else ''))
        else:
            level, message = DiagnosticStatus.OK, f'recording {len(self.writer.counters)} topics, nothing dropped'
        status = DiagnosticStatus(level=level, name=DIAGNOSTIC_NAME, message=message,
                                  hardware_id=self.get_fully_qualified_name(), values=values)
        array = DiagnosticArray(status=[status])
        stamp = self._intake.now_ns if self._intake.simulated else time.time_ns()
        array.header.stamp.sec, array.header.stamp.nanosec = divmod(stamp or 0, 1_000_000_000)
        return array

    def _missed(self) -> int:
        return sum(c.missed_in_dds for c in self.writer.counters.values())

    def _unexpected_drops(self) -> int:
        return sum(c.unexpected_drops for c in self.writer.counters.values())

    def close(self) -> dict:
        """Stop subscribing, write what is queued, close the bag; log and return the counts."""
        if self._closed:
            return self.report()
        self._closed = True
        if self.context.ok():
            while self.take():  # what DDS still holds, up to the last message
                pass
        for subscription in self._subscriptions_by_topic.values():
            self.destroy_subscription(subscription)
        self.writer.close()
        report = self.report()
        logger = self.get_logger()
        for counters in self.writer.counters.values():
            line = (f'{counters.topic}: received {counters.received}, written {counters.written}, '
                    f'dropped {counters.dropped}')
            if counters.sent_before_matching:
                line += (f'; its publishers had sent {counters.sent_before_matching} before their first '
                         'that reached the recorder')
            if counters.unexpected_drops:
                reasons = ', '.join(f'{reason} {n}' for reason, n in counters.dropped_by_reason().items() if n)
                logger.warn(f'{line} (dropped: {reasons})')
            elif counters.expected_losses:
                logger.info(f'{line} (lost in transport: best effort by design)')
            else:
                logger.info(line)
        totals = report['totals']
        expected = sum(c.expected_losses for c in self.writer.counters.values())
        summary = (f'recorded {totals["written"]} of {totals["received"]} received messages on '
                   f'{len(report["topics"])} topics to {report["bag"]}; dropped {totals["dropped"]}'
                   + (f' ({expected} of them lost in transport on best-effort topics, as expected)'
                      if expected else ''))
        if self.writer.error is not None:
            logger.error(f'{summary}; the bag is incomplete: {self.writer.error!r}')
        elif self._unexpected_drops():
            logger.warn(summary)
        else:
            logger.info(summary)
        if self.context.ok():
            self._diagnostics.publish(self._diagnostic_array())
        return report

    def report(self) -> dict:
        return {
            'bag': str(self.writer.bag.path),
            'files': [str(p) for p in self.writer.bag.files],
            **self.writer.report(),
            'error': repr(self.writer.error) if self.writer.error is not None else None,
        }


def _spin(node: Recorder, executor, stop) -> int:
    """Record until a stop request; exit 1 with one line when writing the bag failed."""
    try:
        node.spin(executor, stop)
    except (rosbag2.BagError, OSError) as error:
        print(f'recorder: {error}', file=sys.stderr)
        return 1
    return 0


def _finish(node: Recorder, code: int) -> int:
    """Take what DDS still holds, close the bag whole; exit 1 if it is incomplete."""
    return 1 if node.close()['error'] else code


def _still_closing(_signum: int) -> None:
    write_to_stderr('recorder: still closing the bag; signal ignored\n')


def run(args: list[str] | None = None, parameter_overrides: list[Parameter] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM/SIGHUP; exit code 0, 2 for refused parameters,
    1 for a bag that could not be written (capsubot_common.node_main)."""
    return run_node('recorder', lambda start: Recorder(start.argv, parameter_overrides or []),
                    args=args, summary=__doc__, parameters=PARAMETERS, spin=_spin,
                    finish=_finish, on_repeated_signal=_still_closing,
                    start_errors=(rosbag2.BagError, OSError))


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == '__main__':
    main()
