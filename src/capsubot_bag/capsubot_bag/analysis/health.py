"""Completeness of a recording: gaps in the stamps of the periodic topics, the recorder's drops."""
from __future__ import annotations

import dataclasses
import json
import pathlib
import struct
from collections.abc import Sequence

import numpy as np

from capsubot_common import names

from .. import rosbag2
from .loading import decoded_messages
from .tables import json_safe

PERIODIC_TOPICS = (names.qualify(names.STATE), names.qualify(names.TRACKING))
"""Topics published at a fixed rate with header stamps (the simulator's 1 kHz state and the
240 Hz tracking): a gap in their stamps is a message missing from the recording."""
GAP_FACTOR = 1.5
"""A stamp interval longer than GAP_FACTOR nominal periods is a gap."""
RECORDER_DIAGNOSTIC = 'capsubot_bag: recorder'


@dataclasses.dataclass
class StampGaps:
    """Gaps in the header stamps of one periodic topic.

    period_s: the nominal period, the median stamp interval (s); gaps: (stamp before the gap s,
    gap length s, samples missing) for every interval longer than GAP_FACTOR periods;
    missing: samples missing in all; duplicates: repeated stamps.
    """

    topic: str
    messages: int
    first_s: float
    last_s: float
    period_s: float
    gaps: list
    missing: int
    duplicates: int

    @property
    def largest_s(self) -> float:
        return max((g[1] for g in self.gaps), default=0.0)

    def as_dict(self) -> dict:
        return {'topic': self.topic, 'messages': self.messages, 'first_s': self.first_s,
                'last_s': self.last_s, 'period_s': self.period_s, 'gap_count': len(self.gaps),
                'missing': self.missing, 'largest_gap_s': self.largest_s,
                'duplicates': self.duplicates,
                'gaps': [{'after_s': a, 'gap_s': g, 'missing': m} for a, g, m in self.gaps]}


def _starts_with_header(definition: str) -> bool:
    """True when a ros2msg definition's first field is a std_msgs/Header."""
    for line in definition.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            return line.split()[0] in ('std_msgs/Header', 'Header', 'std_msgs/msg/Header')
    return False


def header_stamps(path, topic: str) -> np.ndarray | None:
    """Header stamps (ns, in recording order) of a topic whose messages start with a
    std_msgs/Header; None if the topic is not in the bag or has no header."""
    types = {t.name: t.type for t in rosbag2.read_topics(path)}
    if topic not in types:
        return None
    definitions = rosbag2.message_definitions(path)
    if not _starts_with_header(definitions.get(types[topic], '')):
        return None
    stamps = []
    decoder = None
    for message in rosbag2.read_messages(path, [topic]):
        data = message.data
        if len(data) >= 12 and data[0] == 0 and data[1] in (0, 1):  # plain CDR: the stamp is first
            sec, nanosec = struct.unpack_from('<iI' if data[1] else '>iI', data, 4)
        else:
            if decoder is None:
                from mcap_ros2._dynamic import generate_dynamic
                decoder = generate_dynamic(message.type, definitions[message.type])[message.type]
            stamp = decoder(data).header.stamp
            sec, nanosec = stamp.sec, stamp.nanosec
        stamps.append(sec * 1_000_000_000 + nanosec)
    return np.asarray(stamps, dtype=np.int64)


def find_stamp_gaps(topic: str, stamps_ns: np.ndarray, period_s: float | None = None,
                    window: tuple[float, float] | None = None) -> StampGaps | None:
    """Gaps in a periodic topic's stamps (ns), within `window` (s, s) if given; the nominal
    period is the median interval unless given. None with fewer than 3 stamps."""
    stamps = np.sort(np.asarray(stamps_ns, dtype=np.int64))
    if window is not None:
        lo, hi = (int(round(t * 1e9)) for t in window)
        stamps = stamps[(stamps >= lo) & (stamps <= hi)]
    if len(stamps) < 3:
        return None
    steps = np.diff(stamps)
    duplicates = int(np.count_nonzero(steps == 0))
    steps = steps[steps > 0]
    if period_s is None:
        if not len(steps):
            return None
        period_ns = float(np.median(steps))
    else:
        period_ns = float(period_s) * 1e9
    unique = np.unique(stamps)
    intervals = np.diff(unique)
    at = np.nonzero(intervals > GAP_FACTOR * period_ns)[0]
    gaps = [(float(unique[i]) * 1e-9, float(intervals[i]) * 1e-9,
             int(round(intervals[i] / period_ns)) - 1) for i in at]
    return StampGaps(topic, int(len(stamps)), float(stamps[0]) * 1e-9, float(stamps[-1]) * 1e-9,
                     period_ns * 1e-9, gaps, sum(g[2] for g in gaps), duplicates)


def stamp_gaps(path, topics: Sequence[str] = PERIODIC_TOPICS,
               window: tuple[float, float] | None = None) -> list[StampGaps]:
    """StampGaps of each of `topics` the bag holds with header stamps."""
    found = []
    for topic in topics:
        stamps = header_stamps(path, topic)
        if stamps is None:
            continue
        gaps = find_stamp_gaps(topic, stamps, window=window)
        if gaps is not None:
            found.append(gaps)
    return found


def recorder_drops(path, namespace: str | None = None) -> dict | None:
    """The recorder's drop report: from metadata.yaml custom_data (a bag closed whole), else from
    the last recorder status on /diagnostics in the bag (a bag of a killed recorder: up to its
    last second); None if neither is there. Keys: source, topics (per topic received, written,
    dropped, dropped_by_reason), totals. With `namespace`, only a recorder of that namespace
    counts (/diagnostics is global: a bag holds every suite's recorder status)."""
    from ..recording import RECORDING_REPORT_KEY
    metadata = rosbag2.read_metadata(path) if pathlib.Path(path).is_dir() else None
    custom = (metadata or {}).get('custom_data') or {}
    if RECORDING_REPORT_KEY in custom:
        try:
            report = json.loads(custom[RECORDING_REPORT_KEY])
        except ValueError as error:
            raise rosbag2.BagError(f'{path}: custom_data {RECORDING_REPORT_KEY} is not JSON: {error}') from None
        return {'source': 'metadata.yaml custom_data', **report}
    last = None
    if '/diagnostics' in {t.name for t in rosbag2.read_topics(path)}:
        for _, _, message in decoded_messages(path, ['/diagnostics']):
            for status in message.status:
                if status.name == RECORDER_DIAGNOSTIC and (
                        namespace is None or names.namespace_of(status.hardware_id) == namespace):
                    last = {kv.key: kv.value for kv in status.values}
    if last is None:
        return None
    topics = []
    for key in last:
        if key.endswith(' received') and key.startswith('/'):
            topic = key[:-len(' received')]
            reasons = {k[len(topic) + len(' dropped '):]: int(v) for k, v in last.items()
                       if k.startswith(f'{topic} dropped ')}
            topics.append({'topic': topic, 'received': int(last[key]),
                           'written': int(last.get(f'{topic} written', 0)),
                           'dropped': int(last.get(f'{topic} dropped', 0)), 'dropped_by_reason': reasons,
                           'best_effort': last.get(f'{topic} best effort') == 'True'})
    totals = {k: int(last.get(k, 0)) for k in ('received', 'written', 'dropped')}
    return {'source': 'last recorder status on /diagnostics (the bag was not closed)',
            'topics': topics, 'totals': totals}


def recording_health(path, topics: Sequence[str] = PERIODIC_TOPICS,
                     namespace: str | None = None) -> dict:
    """What a recording misses: the recorder's drop report and the stamp gaps of periodic topics."""
    return json_safe({'drops': recorder_drops(path, namespace),
                       'stamp_gaps': [g.as_dict() for g in stamp_gaps(path, topics)]})


def health_text(health: dict, max_gaps: int = 5) -> str:
    """The drop report and the stamp gaps as text (the largest `max_gaps` gaps per topic)."""
    parts = ['\n## Recording completeness\n']
    drops = health.get('drops')
    if drops is None:
        parts.append('recorder drop report: none in this bag (not recorded by capsubot record)\n')
    else:
        totals = drops['totals']
        parts.append(f'recorder ({drops["source"]}): {totals["written"]} of {totals["received"]} '
                     f'received messages written, {totals["dropped"]} dropped\n')
        for topic in drops['topics']:
            if topic['dropped']:
                reasons = ', '.join(f'{k} {v}' for k, v in topic['dropped_by_reason'].items() if v)
                expected = (' (best effort: transport losses are expected)'
                            if topic.get('best_effort') else '')
                parts.append(f'- {topic["topic"]}: dropped {topic["dropped"]} ({reasons}){expected}\n')
    for gaps in health.get('stamp_gaps', []):
        line = (f'{gaps["topic"]}: {gaps["messages"]} stamps every {gaps["period_s"] * 1e3:.4g} ms over '
                f'{gaps["last_s"] - gaps["first_s"]:.3f} s; ')
        if not gaps['gap_count']:
            parts.append(line + 'no gap\n')
            continue
        plural = 's' if gaps['gap_count'] > 1 else ''
        parts.append(line + f'{gaps["gap_count"]} gap{plural}, {gaps["missing"]} samples missing, the largest '
                            f'{gaps["largest_gap_s"] * 1e3:.4g} ms\n')
        for gap in sorted(gaps['gaps'], key=lambda g: -g['gap_s'])[:max_gaps]:
            parts.append(f'  - after {gap["after_s"]:.6f} s: {gap["gap_s"] * 1e3:.4g} ms, '
                         f'{gap["missing"]} missing\n')
    return ''.join(parts)
