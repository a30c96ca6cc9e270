"""The `recorder` node: records topics to a rosbag2 MCAP bag, as `ros2 bag record -s mcap`.

Every `discovery_interval` seconds it looks for topics that match its selection
(all, or `topics` + `regex`, minus `exclude`; /clock too when use_sim_time is
true) and that have a publisher, and subscribes with a QoS every publisher serves
(best effort if one is, transient local if all are; depth
recording.SUBSCRIPTION_DEPTH) and raw=True, so messages arrive as CDR bytes and
are never deserialised. Callbacks only queue the bytes with their receive time
(wall clock, or the node clock with use_sim_time); a writer thread writes the bag
(recording.QueuedBagWriter). The executor is rclpy's EventsExecutor (C++): on
the development machine it took in about 33 000 small messages per second where
the SingleThreadedExecutor managed 16 000 and lost some (bench/bench_recorder.py
measures the whole recorder).

On SIGINT/SIGTERM it stops subscribing, writes what is queued, closes the bag
whole (summary, metadata.yaml) and logs what each topic received, wrote and
dropped. Parameters are read at start.
"""
from __future__ import annotations

import datetime
import sys
import time

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from capsubot_common.node_args import check_node_parameters, exit_if_help
from capsubot_common.signals import ignore_stop_signals

from . import recording, rosbag2, schemas
from .ros_interop import (message_class, parameter_value, qos_from_dict, qos_to_dict, spin_until_stopped,
                          type_hash_text)

PARAMETERS = {
    'output': ('', 'Bag directory to create; empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory.'),
    'topics': ([], 'Topics to record (empty list: all, unless regex is set).'),
    'regex': ('', 'Also record topics whose name matches this regular expression (re.search).'),
    'exclude': ('', 'Do not record topics whose name matches this regular expression.'),
    'discovery_interval': (0.1, 'Seconds between looks for new topics.'),
    'max_bag_size': (0, 'Bytes per .mcap file before a new one is started (0: no split; else >= 1024).'),
    'max_bag_duration': (0.0, 'Seconds of recording per .mcap file before a new one (0: no split).'),
    'storage_chunk_size': (rosbag2.DEFAULT_CHUNK_SIZE, 'Bytes of messages per zstd chunk of the MCAP file.'),
    'flush_interval': (1.0, 'Seconds after which an unfilled chunk is put on disk anyway, bounding '
                            'what a hard kill loses (0: only full chunks).'),
    'max_queue': (200_000, 'Messages waiting for the writer thread before new ones are dropped.'),
}
_RANGES = {
    'discovery_interval': FloatingPointRange(from_value=0.01, to_value=60.0),
    'max_bag_size': IntegerRange(from_value=0, to_value=2 ** 62, step=1),
    'max_bag_duration': FloatingPointRange(from_value=0.0, to_value=1e9),
    'storage_chunk_size': IntegerRange(from_value=1, to_value=2 ** 31, step=1),
    'flush_interval': FloatingPointRange(from_value=0.0, to_value=3600.0),
    'max_queue': IntegerRange(from_value=1, to_value=100_000_000, step=1),
}


def default_bag_name(now: datetime.datetime | None = None) -> str:
    """rosbag2's default bag name, e.g. rosbag2_2024_05_23-14_02_11."""
    return (now or datetime.datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class Recorder(Node):
    """Subscribes to the selected topics and writes every message to the bag."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        for name, (default, description) in PARAMETERS.items():
            descriptor = ParameterDescriptor(description=description)
            limits = _RANGES.get(name)
            if isinstance(limits, FloatingPointRange):
                descriptor.floating_point_range = [limits]
            elif isinstance(limits, IntegerRange):
                descriptor.integer_range = [limits]
            # A list parameter is declared by type (an empty default would be typed byte[]).
            self.declare_parameter(name, Parameter.Type.STRING_ARRAY if isinstance(default, list)
                                   else default, descriptor)
        check_node_parameters(self)  # a misspelt parameter or a file without our section
        self.add_on_set_parameters_callback(self._reject_changes)

        value = {name: parameter_value(self, name, default)
                 for name, (default, _) in PARAMETERS.items()}
        topics = [t for t in (value['topics'] or []) if t.strip()]
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.selection = recording.TopicSelection(
            topics, value['regex'], value['exclude'], always=['/clock'] if use_sim_time else [])
        output = value['output'] or default_bag_name()
        bag = rosbag2.BagWriter(output, chunk_size=value['storage_chunk_size'],
                                max_bag_size=value['max_bag_size'],
                                max_bag_duration=value['max_bag_duration'])
        self.writer = recording.QueuedBagWriter(bag, max_queue=value['max_queue'],
                                                flush_interval=value['flush_interval']).start()
        self._now_ns = self._sim_now_ns if use_sim_time else time.time_ns
        self._subscriptions_by_topic: dict = {}
        self._skipped: set[str] = set()
        self._reported_errors: set[str] = set()
        self._closed = False
        # Discovery is a wall-clock matter: with use_sim_time a timer on the ROS
        # clock would not fire before the first /clock message.
        self._discovery_timer = self.create_timer(value['discovery_interval'], self._discover,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'recording to {bag.path} ({"all topics" if self.selection.records_all else "selected topics"}'
            f'{", log time = simulated time" if use_sim_time else ""})')
        self._discover()

    def _sim_now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _reject_changes(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in PARAMETERS:
                return SetParametersResult(
                    successful=False,
                    reason=f'{parameter.name} is read when the recorder starts; restart it to change it')
        return SetParametersResult(successful=True)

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
            self._subscribe(name, types, publishers)

    def _subscribe(self, name: str, types: list[str], publishers) -> None:
        type_name = types[0]
        if len(types) > 1:
            self.get_logger().warn(f'{name} has several types {types}; recording {type_name}')
        try:
            msg_class = message_class(type_name)
            definition = schemas.message_definition(type_name)
        except (ImportError, AttributeError, LookupError, ValueError) as error:
            self._skipped.add(name)
            self.get_logger().warn(f'not recording {name}: type {type_name} is not installed ({error})')
            return
        offered = [qos_to_dict(info.qos_profile) for info in publishers]
        type_hash = next((type_hash_text(info.topic_type_hash) for info in publishers
                          if type_hash_text(info.topic_type_hash)), '') or schemas.type_hash(type_name) or ''
        counters = self.writer.add_topic(
            rosbag2.TopicMetadata(name, type_name, offered, type_hash), definition)
        qos = recording.subscription_qos(offered)
        self._subscriptions_by_topic[name] = self.create_subscription(
            msg_class, name, self.writer.make_callback(counters, self._now_ns),
            qos_from_dict(qos), raw=True)
        self.get_logger().info(f'subscribed to {name} [{type_name}] ({qos["reliability"]}, '
                               f'{qos["durability"]})')

    def close(self) -> dict:
        """Stop subscribing, write what is queued, close the bag; log and return the counts."""
        if self._closed:
            return self.report()
        self._closed = True
        self.destroy_timer(self._discovery_timer)
        for subscription in self._subscriptions_by_topic.values():
            self.destroy_subscription(subscription)
        self.writer.close()
        report = self.report()
        logger = self.get_logger()
        for counters in self.writer.counters.values():
            line = (f'{counters.topic}: received {counters.received}, written {counters.written}, '
                    f'dropped {counters.dropped}')
            (logger.warn if counters.dropped else logger.info)(line)
        totals = report['totals']
        summary = (f'recorded {totals["written"]} of {totals["received"]} received messages on '
                   f'{len(report["topics"])} topics to {report["bag"]}; dropped {totals["dropped"]}')
        if self.writer.error is not None:
            logger.error(f'{summary}; the bag is incomplete: {self.writer.error!r}')
        else:
            (logger.warn if totals['dropped'] else logger.info)(summary)
        return report

    def report(self) -> dict:
        return {
            'bag': str(self.writer.bag.path),
            'files': [str(p) for p in self.writer.bag.files],
            'topics': [c.as_dict() for c in self.writer.counters.values()],
            'totals': self.writer.totals(),
            'error': repr(self.writer.error) if self.writer.error is not None else None,
        }


def run(args: list[str] | None = None, parameter_overrides: list[Parameter] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; exit code 0, 1 for bad parameters or a failed write."""
    from rclpy.experimental import EventsExecutor

    exit_if_help(sys.argv if args is None else ['recorder', *args], 'recorder', __doc__,
                 ((name, default, text) for name, (default, text) in PARAMETERS.items()))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    try:
        node = Recorder(parameter_overrides=parameter_overrides or [])
        executor = EventsExecutor()
        executor.add_node(node)
        # EventsExecutor.spin() of rclpy 7.1 neither fires timers nor sees signals; spin_once does.
        spin_until_stopped(executor, node.context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, rosbag2.BagError, OSError, ParameterException) as error:
        print(f'recorder: {error}', file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            report = node.close()
            if report['error']:
                code = 1
            node.destroy_node()
        rclpy.try_shutdown()
        ignore_stop_signals()  # a repeated Ctrl-C while the interpreter exits changes nothing
    return code


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == '__main__':
    main()
