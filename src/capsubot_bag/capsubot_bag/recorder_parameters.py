"""The recorder's parameters: the spec table (no rclpy). All are read when it starts."""
from __future__ import annotations

from capsubot_common.parameters import DOUBLE, INTEGER, STRING, STRING_ARRAY, ParameterSpec, ParameterTable

from . import recording, rosbag2

PARAMETERS = ParameterTable('recorder', 'capsubot_bag', (
    ParameterSpec('output', STRING, '', '', 'bag directory to create; empty: '
                  'rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory'),
    ParameterSpec('topics', STRING_ARRAY, [], '', 'topics to record (empty list: all, unless '
                  'regex is set)'),
    ParameterSpec('regex', STRING, '', '', 'also record topics whose name matches this regular '
                  'expression (re.search)'),
    ParameterSpec('exclude', STRING, '', '', 'do not record topics whose name matches this '
                  'regular expression'),
    ParameterSpec('declared_topics', STRING_ARRAY, [], '', "topics subscribed to at start, "
                  "before they have a publisher: 'NAME TYPE RELIABILITY DURABILITY' each "
                  '(reliable|best_effort, volatile|transient_local: the QoS their publishers '
                  'offer)'),
    ParameterSpec('discovery_interval', DOUBLE, 0.1, 's', 'between looks for new topics',
                  range=(0.01, 60.0)),
    ParameterSpec('max_bag_size', INTEGER, 0, 'B', 'bytes per .mcap file before a new one is '
                  'started (0: no split; else >= 1024)', range=(0, 2 ** 62)),
    ParameterSpec('max_bag_duration', DOUBLE, 0.0, 's', 'recording per .mcap file before a new '
                  'one (0: no split)', range=(0.0, 1e9)),
    ParameterSpec('storage_chunk_size', INTEGER, rosbag2.DEFAULT_CHUNK_SIZE, 'B', 'messages per '
                  'zstd chunk of the MCAP file', range=(1, 2 ** 31)),
    ParameterSpec('flush_interval', DOUBLE, recording.DEFAULT_FLUSH_INTERVAL, 's', 'after which '
                  'the chunk in progress is written and fsynced even if not full, bounding what '
                  'a hard kill or a power loss can take (0: only full chunks)',
                  range=(0.0, 3600.0)),
    ParameterSpec('max_queue', INTEGER, 200_000, '', 'messages waiting for the writer thread '
                  'before new ones are dropped', range=(1, 100_000_000)),
))
