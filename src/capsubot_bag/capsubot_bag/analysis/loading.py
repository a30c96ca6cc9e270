"""A recording's tracking samples and applied schedules, decoded with the bag's own schemas (no rclpy).

Messages are decoded by the schemas stored in the bag (mcap-ros2-support), so bags from
`ros2 bag record` work too; cut (hard-killed) bags are read up to the cut.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from capsubot_common import names, topics

from .. import rosbag2
from .gaps import Gap, sequence_gaps

# The root namespace's topics; RecordingTopics.of(namespace) for another robot's.
TRACKING_TOPIC = names.qualify(names.TRACKING)
SCHEDULE_TOPIC = names.qualify(names.SCHEDULE)
CMD_VEL_TOPIC = names.qualify(names.CMD_VEL)
CONTROLLER_STATUS_TOPIC = names.qualify(names.CONTROLLER_STATUS)
SUPPLY_STATE_TOPIC = names.qualify(names.SUPPLY_STATE)
PWM_TOPIC = names.qualify(names.PWM)
ACTIVE = 'active'
"""The driver's supply_state.state while it drives the output."""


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


@dataclasses.dataclass(frozen=True)
class RecordingTopics:
    """The topics of one robot the analysis reads (fully qualified)."""

    tracking: str = TRACKING_TOPIC
    schedule: str = SCHEDULE_TOPIC
    cmd_vel: str = CMD_VEL_TOPIC
    controller_status: str = CONTROLLER_STATUS_TOPIC
    supply_state: str = SUPPLY_STATE_TOPIC
    pwm: str = PWM_TOPIC

    @classmethod
    def of(cls, namespace: str = names.ROOT, tracking: str | None = None,
           schedule: str | None = None) -> RecordingTopics:
        """The topics of the robot in `namespace` (tracking and schedule may be others)."""
        def qualified(name: str) -> str:
            return names.qualify(name, namespace)
        return cls(tracking or qualified(names.TRACKING), schedule or qualified(names.SCHEDULE),
                   qualified(names.CMD_VEL), qualified(names.CONTROLLER_STATUS),
                   qualified(names.SUPPLY_STATE), qualified(names.PWM))


@dataclasses.dataclass(frozen=True)
class OutputEvent:
    """The driver's output went off without a command: it left the active state (a latch, a
    deactivation) at `time` (s), as its supply_state says; `reason` its state and stop reason."""

    time: float
    reason: str


@dataclasses.dataclass
class Recording:
    """Tracking samples (s, m) in time order and the commands in start order, and what the
    bag knows about them besides.

    velocity_commands: (s, m/s, publication number or 0) of every velocity command message in
    time order, from `velocity_topic` (the controller's status, by its stamps, or cmd_vel);
    empty without.
    output_events: the driver leaving its active state (supply_state).
    gaps: per topic, the messages missing from the recording where their numbers locate
    them (capsubot_bag.analysis.gaps); unlocated: per topic, how many more the recorder
    counted lost (its report) than the numbers locate.
    """

    time: np.ndarray
    housing: np.ndarray
    core: np.ndarray
    commands: list[Command]
    velocity_commands: list[tuple[float, float, int]] = dataclasses.field(default_factory=list)
    velocity_topic: str = ''
    output_events: list[OutputEvent] = dataclasses.field(default_factory=list)
    gaps: dict[str, list[Gap]] = dataclasses.field(default_factory=dict)
    unlocated: dict[str, int] = dataclasses.field(default_factory=dict)
    bag: str = ''
    topics: RecordingTopics = RecordingTopics()

    def gaps_of(self, topic: str) -> list[Gap]:
        return self.gaps.get(topic, [])


def stamp_seconds(stamp) -> float:
    """A builtin_interfaces/Time as seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def decoded_records(path, topics: Iterable[str]):
    """(stored message, decoded message) of a bag, decoded with the bag's own schemas."""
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
        yield message, decoded


def decoded_messages(path, topics: Iterable[str]):
    """(topic, log time ns, decoded message) of a bag, decoded with the bag's own schemas."""
    for message, decoded in decoded_records(path, topics):
        yield message.topic, message.log_time, decoded


def load_recording(path, tracking_topic: str = TRACKING_TOPIC, schedule_topic: str = SCHEDULE_TOPIC,
                   namespace: str = names.ROOT) -> Recording:
    """Tracking, schedules, velocity commands, the driver's output events and the gaps of a
    bag; raises BagError without tracking, or with neither schedules nor velocity commands."""
    chosen = RecordingTopics.of(namespace, tracking_topic, schedule_topic)
    samples = []
    commands = []
    statuses: list[tuple[float, float, int]] = []  # (stamp s, commanded m/s, publication number)
    twists: list[tuple[float, float, int]] = []  # (log time s, linear.x m/s, publication number)
    states: list[tuple[float, str, str]] = []  # (stamp s, state, stop reason)
    numbers: dict[str, list[tuple[float, int]]] = {chosen.pwm: []}
    wanted = [chosen.tracking, chosen.schedule, chosen.cmd_vel, chosen.controller_status,
              chosen.supply_state, chosen.pwm]
    for stored, message in decoded_records(path, wanted):
        topic = stored.topic
        if topic == chosen.tracking:
            samples.append((stamp_seconds(message.header.stamp), message.housing, message.core))
        elif topic == chosen.schedule:
            commands.append(Command(
                start=stamp_seconds(message.start_time), period=float(message.period),
                duty=float(message.duty), amplitude=float(message.amplitude),
                output_enabled=bool(message.output_enabled), sequence=int(message.sequence),
                reason=str(message.reason)))
        elif topic == chosen.controller_status:
            statuses.append((stamp_seconds(message.header.stamp), float(message.commanded_velocity),
                             stored.sequence))
        elif topic == chosen.cmd_vel:
            twists.append((stored.log_time * 1e-9, float(message.linear.x), stored.sequence))
        elif topic == chosen.supply_state:
            states.append((stamp_seconds(message.header.stamp), str(message.state), str(message.stop_reason)))
        else:
            numbers[topic].append((stored.log_time * 1e-9, stored.sequence))
    if not samples:
        raise rosbag2.BagError(f'{path} has no message on {chosen.tracking}')
    if not commands and not twists and not any(math.isfinite(v) for _, v, _ in statuses):
        raise rosbag2.BagError(f'{path} has no message on {chosen.schedule} and no velocity command '
                               f'({chosen.controller_status}, {chosen.cmd_vel})')
    data = np.array(sorted(samples), dtype=float)
    commands.sort(key=lambda c: (c.start, c.sequence))
    gaps = {chosen.schedule: schedule_gaps(chosen.schedule, commands),
            chosen.pwm: sequence_gaps(chosen.pwm, numbers[chosen.pwm])}
    velocity_topic, velocity = '', []
    stamped = [item for item in statuses if math.isfinite(item[1])]
    for topic, stream in ((chosen.controller_status, stamped), (chosen.cmd_vel, twists)):
        if stream:
            velocity_topic = topic
            all_messages = statuses if topic == chosen.controller_status else twists
            gaps[topic] = sequence_gaps(topic, [(t, n) for t, _, n in all_messages])
            velocity = sorted(stream)
            break
    return Recording(data[:, 0], data[:, 1], data[:, 2], commands, velocity, velocity_topic,
                     output_events(sorted(states)), gaps, unlocated_losses(path, gaps, namespace),
                     str(path), chosen)


def schedule_gaps(topic: str, commands: Sequence[Command]) -> list[Gap]:
    """Schedules missing from the recording by the driver's own numbering (+1 per schedule;
    the output-off schedule `capsubot up` latches for a dead driver is not numbered so)."""
    numbered = [(c.start, c.sequence) for c in commands
                if 0 < c.sequence < topics.SUBSTITUTE_SCHEDULE_SEQUENCE]
    return sequence_gaps(topic, numbered)


def output_events(states: Sequence[tuple[float, str, str]]) -> list[OutputEvent]:
    """Each time the driver's supply_state leaves the active state (stamp s, state, stop reason
    in time order): its output went off without a command."""
    events = []
    previous = ''
    for t, state, stop_reason in states:
        if previous == ACTIVE and state != ACTIVE:
            events.append(OutputEvent(t, f'driver {state}' + (f': {stop_reason}' if stop_reason else '')))
        previous = state
    return events


def unlocated_losses(path, gaps: dict[str, list[Gap]], namespace: str) -> dict[str, int]:
    """Per topic: messages the recorder's report counts lost (missed in DDS) beyond those
    the numbers locate; {} without a report."""
    from .health import recorder_drops
    report = recorder_drops(path, namespace)
    if report is None:
        return {}
    unlocated = {}
    for entry in report['topics']:
        topic = entry['topic']
        if topic not in gaps:
            continue
        missed = int(entry.get('dropped_by_reason', {}).get('missed_in_dds', 0))
        located = sum(gap.missing for gap in gaps[topic])
        if missed > located:
            unlocated[topic] = missed - located
    return unlocated
