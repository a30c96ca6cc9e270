"""What the recorder does apart from ROS: choosing topics, QoS towards publishers, a writer thread (no rclpy).

The recorder node takes serialized messages with their MessageInfo from its
subscriptions every poll and hands them to `Intake.receive` (counting, time stamps,
a deque append: taking is never held up by compression or disk writes); a thread takes
them from the queue and writes the bag (`QueuedBagWriter`). Every topic has counters:
received, written (in the bag) and dropped, by reason (DROP_REASONS): messages the
publisher sent that never arrived (from gaps in the publication sequence numbers), a
full queue, no /clock in simulated time, a topic that cannot be written, a failed write.

The modules: `topics` (which topics: declarations and the selection), `qos` (towards the
publishers and for replay) and `writer` (Intake, QueuedBagWriter and the counters); what the
nodes and tests use is importable from here.
"""
from .qos import PLAYBACK_DEFAULT_DEPTH, SUBSCRIPTION_DEPTH, incompatibility, playback_qos, subscription_qos
from .topics import (
    CLOCK_DECLARATION,
    CLOCK_TOPIC,
    DeclaredTopic,
    TopicSelection,
    is_hidden,
    normalize_topic,
    parse_declared_topics,
)
from .writer import (
    DEFAULT_FLUSH_INTERVAL,
    DROP_REASONS,
    RECORDING_REPORT_KEY,
    Intake,
    PublisherSequences,
    QueuedBagWriter,
    TopicCounters,
    clock_time_ns,
)

__all__ = [
    'CLOCK_DECLARATION', 'CLOCK_TOPIC', 'DEFAULT_FLUSH_INTERVAL', 'DROP_REASONS', 'PLAYBACK_DEFAULT_DEPTH',
    'RECORDING_REPORT_KEY', 'SUBSCRIPTION_DEPTH', 'DeclaredTopic', 'Intake', 'PublisherSequences',
    'QueuedBagWriter', 'TopicCounters', 'TopicSelection', 'clock_time_ns', 'incompatibility', 'is_hidden',
    'normalize_topic', 'parse_declared_topics', 'playback_qos', 'subscription_qos',
]
