"""A recording's tracking samples and applied schedules, decoded with the bag's own schemas (no rclpy).

Messages are decoded by the schemas stored in the bag (mcap-ros2-support), so bags from
`ros2 bag record` work too; cut (hard-killed) bags are read up to the cut.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable

import numpy as np

from capsubot_common import names

from .. import rosbag2

TRACKING_TOPIC = names.qualify(names.TRACKING)  # the root namespace's; --namespace: qualify()
SCHEDULE_TOPIC = names.qualify(names.SCHEDULE)


@dataclasses.dataclass(frozen=True)
class Command:
    """A schedule as applied: from `start` (s) on, `period` (s), `duty`, `amplitude` (V)."""

    start: float
    period: float
    duty: float
    amplitude: float
    output_enabled: bool
    sequence: int = 0
    reason: str = ''

    @property
    def driving(self) -> bool:
        """True when the solenoid is driven (output on, amplitude > 0, a period)."""
        return self.output_enabled and self.amplitude > 0.0 and self.period > 0.0 and 0.0 < self.duty < 1.0

    def same_command(self, other: Command) -> bool:
        if self.driving != other.driving:
            return False
        if not self.driving:
            return True
        return (math.isclose(self.period, other.period, rel_tol=1e-9)
                and math.isclose(self.duty, other.duty, rel_tol=1e-9)
                and math.isclose(self.amplitude, other.amplitude, rel_tol=1e-9))


@dataclasses.dataclass
class Recording:
    """Tracking samples (s, m) in time order and the commands in start order."""

    time: np.ndarray
    housing: np.ndarray
    core: np.ndarray
    commands: list[Command]


def stamp_seconds(stamp) -> float:
    """A builtin_interfaces/Time as seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def decoded_messages(path, topics: Iterable[str]):
    """(topic, log time ns, decoded message) of a bag, decoded with the bag's own schemas."""
    from mcap_ros2._dynamic import generate_dynamic

    definitions = rosbag2.message_definitions(path)
    decoders: dict[str, Callable] = {}  # message type -> the decoder generated from its schema
    for message in rosbag2.read_messages(path, topics):
        decoder = decoders.get(message.type)
        if decoder is None:
            if message.type not in definitions:
                raise rosbag2.BagError(f'{path}: no schema for {message.type}')
            decoder = generate_dynamic(message.type, definitions[message.type])[message.type]
            decoders[message.type] = decoder
        try:
            decoded = decoder(message.data)
        except Exception as error:  # whatever the generated decoder raises on bad bytes
            raise rosbag2.BagError(f'{path}: a {message.type} message on {message.topic} (log time '
                                   f'{message.log_time} ns) does not decode: {error!r}') from None
        yield message.topic, message.log_time, decoded


def load_recording(path, tracking_topic: str = TRACKING_TOPIC,
                   schedule_topic: str = SCHEDULE_TOPIC) -> Recording:
    """Tracking and schedules of a bag; raises BagError if either topic is missing."""
    samples = []
    commands = []
    for topic, _, message in decoded_messages(path, [tracking_topic, schedule_topic]):
        if topic == tracking_topic:
            samples.append((stamp_seconds(message.header.stamp), message.housing, message.core))
        else:
            commands.append(Command(
                start=stamp_seconds(message.start_time), period=float(message.period),
                duty=float(message.duty), amplitude=float(message.amplitude),
                output_enabled=bool(message.output_enabled), sequence=int(message.sequence),
                reason=str(message.reason)))
    if not samples:
        raise rosbag2.BagError(f'{path} has no message on {tracking_topic}')
    if not commands:
        raise rosbag2.BagError(f'{path} has no message on {schedule_topic}')
    data = np.array(sorted(samples), dtype=float)
    commands.sort(key=lambda c: (c.start, c.sequence))
    return Recording(data[:, 0], data[:, 1], data[:, 2], commands)
