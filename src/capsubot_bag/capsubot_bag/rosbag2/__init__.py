"""rosbag2 bags in MCAP storage, written and read as Jazzy's `ros2 bag record -s mcap` does (no rclpy).

A bag is a directory `<name>/` with `metadata.yaml` (rosbag2_bagfile_information,
version 9) and one or more files `<name>_0.mcap`, `<name>_1.mcap`, ... (a new one
when a size or duration limit is reached). Each file has the `ros2` profile, one
`ros2msg` schema per message type holding the full dependency text
(`schemas.message_definition`), one `cdr` channel per topic carrying the
publishers' `offered_qos_profiles` (YAML text) and the `topic_type_hash` (RIHS01)
in its metadata, zstd-compressed chunks with message indexes, a `rosbag2` metadata
record with ROS_DISTRO and `serialized_metadata` (the bag information as YAML) when
the file is opened and again when it is closed, and, at close, the summary (schemas,
channels, statistics, chunk indexes). As in rosbag2, a topic is registered (schema and
channel) when it is added, so a topic that never got a message is still listed, with
message_count 0. metadata.yaml is written the way yaml-cpp writes it (sequences
indented, empty strings as "", an empty custom_data as ~); `custom_data` holds what
the writer's user puts there (the recorder: its drop counts). Log time is the time
the recorder received a message; publish time the publisher's source timestamp (the
log time where it is not known).

Durability: bytes reach the OS only as whole records: when a chunk is complete and on
flush() (which closes the chunk in progress and, by default, fsyncs). A hard kill
(SIGKILL) or a power loss therefore leaves a file that ends at a record boundary, with
every message up to the last flush; only a kill in the middle of that one write call
can cut a record.

Reading (`read_messages`, `read_topics`, `check_bag`): a closed file is read through its
summary. A file without summary (the recorder was killed, or the power went) is read by
scanning its records; `check_bag` names it in its warnings. Anything else is an error
(DamagedFileError, a BagError): not an MCAP file, a file that ends inside a record (cut:
a truncated copy, or a kill in the middle of a write), a record that does not parse, a
chunk that does not decompress or fails its CRC. `recover(bag)` makes a bag whole: every
file that was not closed is rewritten with all the messages before its end or its
damage, then metadata.yaml is written, after which any reader (rosbags, `ros2 bag`,
Foxglove) opens it. The Go CLI `mcap recover FILE -o OUT` does the same for one file.

The modules: `metadata` (metadata.yaml and the topic records), `qos` (QoS profiles in
rosbag2's form), `writer` (BagWriter; not thread-safe: use one thread, the recorder's
writer thread), `scanner` (the records of a file read one by one), `reader` (messages,
topics and schemas of a bag), `check` (check_bag) and `recover`. What the other packages
use is importable from here.
"""
from .check import BagCheck, FileCheck, check_bag
from .errors import BagError, DamagedFileError
from .metadata import METADATA_FILE, TopicMetadata, read_metadata
from .qos import dump_qos_profiles, duration_dict, parse_qos_profiles, qos_profile
from .reader import BagMessage, bag_files, has_summary, message_definitions, read_messages, read_topics
from .recover import recover
from .writer import DEFAULT_CHUNK_SIZE, BagWriter

__all__ = [
    'DEFAULT_CHUNK_SIZE', 'METADATA_FILE', 'BagCheck', 'BagError', 'BagMessage', 'BagWriter',
    'DamagedFileError', 'FileCheck', 'TopicMetadata', 'bag_files', 'check_bag', 'dump_qos_profiles',
    'duration_dict', 'has_summary', 'message_definitions', 'parse_qos_profiles', 'qos_profile',
    'read_messages', 'read_metadata', 'read_topics', 'recover',
]
