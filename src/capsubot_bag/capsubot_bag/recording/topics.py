"""Which topics the recorder records: declared topics (name, type, QoS), the selection by name,
regular expression and exclusion, and names made absolute (no rclpy)."""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Sequence

from capsubot_common import names

from .. import rosbag2

CLOCK_TOPIC = names.CLOCK
RELIABILITIES = ('reliable', 'best_effort')
DURABILITIES = ('volatile', 'transient_local')


@dataclasses.dataclass(frozen=True)
class DeclaredTopic:
    """A topic to subscribe to before it has a publisher: name, type, and the reliability and
    durability its publishers offer."""

    name: str
    type: str
    reliability: str
    durability: str

    def offered_qos(self) -> dict:
        """The publishers' QoS as rosbag2 stores a remote endpoint's (history and depth unknown)."""
        return rosbag2.qos_profile(history='unknown', depth=0, reliability=self.reliability,
                                   durability=self.durability)

    def text(self) -> str:
        """The `declared_topics` item: 'NAME TYPE RELIABILITY DURABILITY'."""
        return f'{self.name} {self.type} {self.reliability} {self.durability}'


CLOCK_DECLARATION = DeclaredTopic(CLOCK_TOPIC, 'rosgraph_msgs/msg/Clock', 'best_effort', 'volatile')


def parse_declared_topics(items: Iterable[str], namespace: str = names.ROOT) -> list[DeclaredTopic]:
    """DeclaredTopics from 'NAME TYPE RELIABILITY DURABILITY' items (a relative NAME is in
    `namespace`, the recorder's); ValueError naming the bad one."""
    declared: list[DeclaredTopic] = []
    for item in items:
        fields = item.split()
        if not fields:
            continue
        if len(fields) != 4:
            raise ValueError(f"declared_topics item {item!r} must be 'NAME TYPE RELIABILITY "
                             f"DURABILITY', e.g. '/cmd_vel geometry_msgs/msg/Twist reliable volatile'")
        name, type_name, reliability, durability = fields
        if reliability not in RELIABILITIES:
            raise ValueError(f'declared_topics item {item!r}: reliability must be one of {RELIABILITIES}')
        if durability not in DURABILITIES:
            raise ValueError(f'declared_topics item {item!r}: durability must be one of {DURABILITIES}')
        declared.append(DeclaredTopic(normalize_topic(name, namespace), type_name, reliability, durability))
    names = [d.name for d in declared]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f'declared_topics names {duplicates} more than once')
    return declared


def normalize_topic(name: str, namespace: str = names.ROOT) -> str:
    """Absolute topic name: a relative one resolved in `namespace` ('/x' for 'x' in the root,
    '/a/x' in /a), as ROS resolves a node's relative names."""
    name = name.strip()
    if not name:
        raise ValueError('topic name is empty')
    return names.qualify(name, namespace)


def is_hidden(name: str) -> bool:
    """True for names with a token starting with '_' (ROS hidden topics, e.g. service events)."""
    return any(token.startswith('_') for token in name.split('/') if token)


def _compile(pattern: str, field: str) -> re.Pattern | None:
    if not pattern:
        return None
    try:
        return re.compile(pattern)
    except re.error as error:
        raise ValueError(f'{field} {pattern!r} is not a valid regular expression: {error}') from None


class TopicSelection:
    """Which topics to record: all (no topics and no regex) or the named ones plus the regex
    matches, minus the exclude matches (re.search, as `ros2 bag record --regex/--exclude-regex`);
    `always` topics (e.g. /clock for simulated time) are recorded whatever the filters say.
    Hidden topics are left out unless named."""

    def __init__(self, topics: Sequence[str] = (), regex: str = '', exclude: str = '',
                 always: Iterable[str] = (), namespace: str = names.ROOT):
        self.topics = frozenset(normalize_topic(t, namespace) for t in topics)
        self.regex = _compile(regex, 'regex')
        self.exclude = _compile(exclude, 'exclude')
        self.always = frozenset(normalize_topic(t) for t in always)

    @property
    def records_all(self) -> bool:
        return not self.topics and self.regex is None

    def matches(self, name: str) -> bool:
        if name in self.always:
            return True
        if name in self.topics:
            return not (self.exclude and self.exclude.search(name))
        if is_hidden(name):
            return False
        if self.exclude and self.exclude.search(name):
            return False
        if self.records_all:
            return True
        return bool(self.regex and self.regex.search(name))
