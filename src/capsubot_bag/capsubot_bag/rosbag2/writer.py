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

The writer is not thread-safe: use one thread (the recorder's writer thread).
"""
from __future__ import annotations

import dataclasses
import io
import os
import pathlib
import re
import struct
import zlib
from typing import Iterable, Iterator, Mapping, Sequence

import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer,
                          Header, Message, MessageIndex, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)
from mcap.stream_reader import CRCValidationError
from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as MCAP_VERSION

from . import schemas

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
STORAGE_IDENTIFIER = 'mcap'
PROFILE = 'ros2'
LIBRARY = f'capsubot_bag 0.1.0; mcap-python/{MCAP_VERSION}'
DEFAULT_CHUNK_SIZE = 768 * 1024
"""Bytes of uncompressed messages per chunk: the C++ mcap writer's default, as rosbag2 uses."""
MIN_SPLIT_SIZE = 1024
"""Smallest max_bag_size rosbag2's MCAP plugin accepts (bytes)."""
TIME_MAX = 2 ** 63 - 1
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
"""RMW_DURATION_INFINITE as rosbag2 writes it."""

QOS_NAMES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                   'best_available'),
}
"""Allowed names of the QoS policies, index = the rmw enum value (metadata versions 4..8 store numbers)."""

_FILE_INDEX = re.compile(r'_(\d+)\.mcap$')


class BagError(RuntimeError):
    """A bag that cannot be written or read as asked."""


class DamagedFileError(BagError):
    """An .mcap file that cannot be read to its end: not MCAP, cut inside a record, or a record
    that does not parse, decompress or match its CRC. `offset`: the byte where reading stopped."""

    def __init__(self, file: os.PathLike | str, offset: int, reason: str):
        self.file = pathlib.Path(file)
        self.offset = int(offset)
        self.reason = reason
        super().__init__(f'{self.file}: {reason} (at byte {self.offset}); `capsubot recover` '
                         'keeps the messages before that point')


class _YamlCppDumper(yaml.SafeDumper):
    """YAML as yaml-cpp (rosbag2) emits it: sequences indented inside mappings, empty
    strings as "", null as ~, no line folding."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


def _represent_str(dumper: yaml.SafeDumper, data: str):
    if data == '':
        return dumper.represent_scalar('tag:yaml.org,2002:str', '', style='"')
    return dumper.represent_str(data)


def _represent_none(dumper: yaml.SafeDumper, _data):
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_YamlCppDumper.add_representer(str, _represent_str)
_YamlCppDumper.add_representer(type(None), _represent_none)


def _dump_yaml(data) -> str:
    return yaml.dump(data, Dumper=_YamlCppDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2 ** 31 - 1)


def duration_dict(nanoseconds: int) -> dict:
    """{'sec', 'nsec'} of a duration in ns (rmw_time_t)."""
    return {'sec': int(nanoseconds) // 1_000_000_000, 'nsec': int(nanoseconds) % 1_000_000_000}


def qos_profile(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                durability: str = 'volatile', deadline: Mapping | None = None,
                lifespan: Mapping | None = None, liveliness: str = 'automatic',
                liveliness_lease_duration: Mapping | None = None,
                avoid_ros_namespace_conventions: bool = False) -> dict:
    """One QoS profile as rosbag2 (metadata version 9) stores it; durations default to infinite."""
    profile = {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability,
        'deadline': dict(deadline or INFINITE_DURATION),
        'lifespan': dict(lifespan or INFINITE_DURATION),
        'liveliness': liveliness,
        'liveliness_lease_duration': dict(liveliness_lease_duration or INFINITE_DURATION),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }
    for policy, names in QOS_NAMES.items():
        if profile[policy] not in names:
            raise ValueError(f'QoS {policy} {profile[policy]!r} is not one of {names}')
    if profile['depth'] < 0:
        raise ValueError(f'QoS depth {depth} must be >= 0')
    return profile


def dump_qos_profiles(profiles: Sequence[Mapping]) -> str:
    """The YAML text of a list of profiles, as in the MCAP channel metadata `offered_qos_profiles`."""
    if not profiles:
        return '[]'
    return _dump_yaml([dict(p) for p in profiles]).rstrip('\n')


def parse_qos_profiles(value: str | Sequence[Mapping] | None) -> list[dict]:
    """Profiles from YAML text or a parsed list; numbers (metadata v4..8) become names."""
    if not value:
        return []
    items = yaml.safe_load(value) if isinstance(value, str) else value
    if not isinstance(items, list):
        raise BagError(f'offered_qos_profiles is not a list: {value!r}')
    profiles = []
    for item in items:
        profile = dict(item)
        for policy, names in QOS_NAMES.items():
            raw = profile.get(policy, 'unknown')
            if isinstance(raw, int):
                profile[policy] = names[raw] if 0 <= raw < len(names) else 'unknown'
            else:
                profile[policy] = str(raw).lower()
        profiles.append(profile)
    return profiles


@dataclasses.dataclass
class TopicMetadata:
    """A recorded topic: name, type ('pkg/msg/Type'), the publishers' QoS, the RIHS01 type hash."""

    name: str
    type: str
    offered_qos_profiles: list = dataclasses.field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'

    def as_yaml_dict(self) -> dict:
        return {
            'name': self.name,
            'type': self.type,
            'serialization_format': self.serialization_format,
            'offered_qos_profiles': [dict(p) for p in self.offered_qos_profiles],
            'type_description_hash': self.type_description_hash,
        }


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One stored message: topic, type, log (receive) and publish time in ns, CDR bytes."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes


@dataclasses.dataclass
class _FileStats:
    path: pathlib.Path
    message_count: int = 0
    start: int = TIME_MAX
    end: int = 0

    def as_yaml_dict(self) -> dict:
        return {
            'path': self.path.name,
            'starting_time': {'nanoseconds_since_epoch': self.start},
            'duration': {'nanoseconds': max(0, self.end - self.start) if self.message_count else 0},
            'message_count': self.message_count,
        }


class _DurableFile:
    """A new file written only in whole pieces: writes are buffered and handed to the OS on
    flush(), all of it; sync() fsyncs. (The mcap writer needs write, tell and flush.)"""

    def __init__(self, path: pathlib.Path):
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise BagError(f'{path} already exists') from None
        self._buffer = bytearray()
        self._written = 0

    def write(self, data) -> int:
        self._buffer += data
        return len(data)

    def tell(self) -> int:
        return self._written + len(self._buffer)

    def flush(self) -> None:
        if not self._buffer:
            return
        buffer, self._buffer = self._buffer, bytearray()
        with memoryview(buffer) as view:
            done = 0
            while done < len(view):
                done += os.write(self._fd, view[done:])
        self._written += len(buffer)

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        self.flush()
        self.sync()
        os.close(self._fd)


class BagWriter:
    """Writes a rosbag2 MCAP bag; see the module docstring for the layout.

    path: the bag directory to create (it must not exist, as for `ros2 bag record -o`).
    chunk_size: bytes of messages per zstd chunk (a chunk is on disk once full).
    max_bag_size: bytes of chunks per file before a new one is started (0: no limit; else
        >= 1024), besides the file's header and metadata record; checked at chunk boundaries,
        so a file may exceed it by up to one chunk.
    max_bag_duration: seconds of log time per file before a new one (0: no limit).
    custom_data: str -> str written as metadata.yaml's custom_data (set it before close()).
    """

    def __init__(self, path: os.PathLike | str, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 max_bag_size: int = 0, max_bag_duration: float = 0.0):
        if int(chunk_size) < 1:
            raise ValueError(f'chunk_size {chunk_size} must be >= 1 byte')
        if int(max_bag_size) < 0 or 0 < int(max_bag_size) < MIN_SPLIT_SIZE:
            raise ValueError(f'max_bag_size {max_bag_size} must be 0 (no split) or >= {MIN_SPLIT_SIZE} bytes')
        if not float(max_bag_duration) >= 0.0:
            raise ValueError(f'max_bag_duration {max_bag_duration} must be >= 0 s (0: no split)')
        self.path = pathlib.Path(path)
        self.chunk_size = int(chunk_size)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(round(float(max_bag_duration) * 1e9))
        self.custom_data: dict[str, str] = {}
        self._topics: dict[str, TopicMetadata] = {}
        self._definitions: dict[str, str] = {}
        self._counts: dict[str, int] = {}
        self._files: list[_FileStats] = []
        self._stream: _DurableFile | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._head_size = 0
        self._closed = False

    # -- lifecycle -------------------------------------------------------
    def open(self) -> 'BagWriter':
        """Create the directory and the first file (its header and metadata record on disk)."""
        if self._writer is not None or self._closed:
            raise BagError(f'bag {self.path} already opened')
        if self.path.exists():
            raise BagError(f'output {self.path} already exists; choose a new bag name')
        self.path.mkdir(parents=True)
        self._start_file()
        return self

    def __enter__(self) -> 'BagWriter':
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def close(self) -> dict:
        """Finish the current file (summary, indexes, footer; fsync) and write metadata.yaml;
        idempotent."""
        if self._writer is not None:
            self._finish_file()
            self._write_metadata_file()
            self._closed = True
        return self.metadata()

    # -- topics and messages ----------------------------------------------
    def add_topic(self, topic: TopicMetadata, definition: str | None = None) -> None:
        """Declare a topic (registered in the file at once, as rosbag2's create_topic does);
        its schema text is looked up if not given.

        Raises schemas.SchemaNotFoundError if the type is not installed and no text is given.
        """
        if topic.name in self._topics:
            raise BagError(f'topic {topic.name} already added')
        if topic.serialization_format != 'cdr':
            raise ValueError(f'serialization_format {topic.serialization_format!r}: only cdr is supported')
        if topic.type not in self._definitions:
            self._definitions[topic.type] = (definition if definition is not None
                                             else schemas.message_definition(topic.type))
        if not topic.type_description_hash:
            topic = dataclasses.replace(topic, type_description_hash=schemas.type_hash(topic.type) or '')
        self._topics[topic.name] = topic
        self._counts[topic.name] = 0
        if self._writer is not None:
            self._register_channel(topic.name)

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None) -> None:
        """Store one CDR message of an added topic; times in ns (publish time defaults to log time)."""
        writer = self._writer
        if writer is None:
            raise BagError(f'bag {self.path} is not open')
        if topic not in self._topics:
            raise BagError(f'topic {topic} was not added to the bag')
        current = self._files[-1]
        if current.message_count and self._should_split(current, log_time):
            self._split()
            writer = self._writer
            current = self._files[-1]
        stream = self._stream
        position = stream.tell()
        writer.add_message(self._channel_ids[topic], log_time, data,
                           log_time if publish_time is None else publish_time)
        if stream.tell() != position:
            # A chunk was completed: hand it to the OS now, so a hard kill cannot lose it.
            stream.flush()
        self._counts[topic] += 1
        current.message_count += 1
        if log_time < current.start:
            current.start = log_time
        if log_time > current.end:
            current.end = log_time

    def flush(self, sync: bool = True) -> None:
        """Close the chunk in progress and hand it to the OS, then (sync) fsync the file, so
        neither a hard kill nor a power loss can take what was written before."""
        if self._writer is not None:
            self._writer.flush()
            if sync:
                self._stream.sync()

    # -- information -----------------------------------------------------
    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return dict(self._counts)

    @property
    def files(self) -> list[pathlib.Path]:
        return [f.path for f in self._files]

    def metadata(self) -> dict:
        """The `rosbag2_bagfile_information` mapping of metadata.yaml as it stands."""
        files = self._files
        count = sum(f.message_count for f in files)
        start = min((f.start for f in files if f.message_count), default=TIME_MAX)
        end = max((f.end for f in files if f.message_count), default=0)
        return {
            'version': METADATA_VERSION,
            'storage_identifier': STORAGE_IDENTIFIER,
            'duration': {'nanoseconds': max(0, end - start) if count else 0},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': topic.as_yaml_dict(), 'message_count': self._counts[name]}
                for name, topic in self._topics.items()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f.path.name for f in files],
            'files': [f.as_yaml_dict() for f in files],
            'custom_data': {str(k): str(v) for k, v in self.custom_data.items()} or None,
            'ros_distro': ROS_DISTRO,
        }

    # -- internals -------------------------------------------------------
    def _should_split(self, current: _FileStats, log_time: int) -> bool:
        if self.max_bag_size and self._stream.tell() - self._head_size >= self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns and log_time - current.start >= self.max_bag_duration_ns)

    def _metadata_record(self) -> dict[str, str]:
        return {'ROS_DISTRO': ROS_DISTRO,
                'serialized_metadata': _dump_yaml(self.metadata()).rstrip('\n')}

    def _start_file(self) -> None:
        index = len(self._files)
        path = self.path / f'{self.path.name}_{index}.mcap'
        self._stream = _DurableFile(path)
        self._writer = Writer(self._stream, chunk_size=self.chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._files.append(_FileStats(path))
        self._schema_ids = {}
        self._channel_ids = {}
        self._writer.add_metadata('rosbag2', self._metadata_record())
        for name in self._topics:
            self._register_channel(name)
        self._stream.flush()
        self._stream.sync()
        self._head_size = self._stream.tell()  # header and metadata record: not counted for a split

    def _finish_file(self) -> None:
        self._writer.add_metadata('rosbag2', self._metadata_record())
        self._writer.finish()
        self._stream.close()
        self._writer = None
        self._stream = None

    def _split(self) -> None:
        self._finish_file()
        self._write_metadata_file()
        self._start_file()

    def _register_channel(self, name: str) -> int:
        topic = self._topics[name]
        schema_id = self._schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                topic.type, 'ros2msg', self._definitions[topic.type].encode('utf-8'))
            self._schema_ids[topic.type] = schema_id
        metadata = {'offered_qos_profiles': dump_qos_profiles(topic.offered_qos_profiles),
                    'topic_type_hash': topic.type_description_hash}
        channel_id = self._writer.register_channel(name, 'cdr', schema_id, metadata)
        self._channel_ids[name] = channel_id
        return channel_id

    def _write_metadata_file(self) -> None:
        target = self.path / METADATA_FILE
        temporary = target.with_suffix('.yaml.tmp')
        with open(temporary, 'w', encoding='utf-8') as stream:
            stream.write(_dump_yaml({'rosbag2_bagfile_information': self.metadata()}))
            stream.flush()
            os.fsync(stream.fileno())
        temporary.replace(target)


# -- reading -----------------------------------------------------------------

MCAP_MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = struct.Struct('<BQ')
_RECORD_TYPES = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
_CHUNK_RECORD_TYPES = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
_READ_ERRORS = (McapError, CRCValidationError, zstandard.ZstdError, struct.error, EOFError,
                UnicodeDecodeError, ValueError, KeyError, IndexError)
"""What the mcap readers raise on a damaged file."""


def _parse(file: pathlib.Path, offset: int, opcode: int, body: bytes):
    """The record of `opcode` in `body`; DamagedFileError if it does not parse to its length."""
    stream = ReadDataStream(io.BytesIO(body))
    kind = _RECORD_TYPES[opcode]
    try:
        record = kind.read(stream, len(body)) if kind is Message else kind.read(stream)
    except _READ_ERRORS as error:
        raise DamagedFileError(file, offset, f'{Opcode(opcode).name.lower()} record does not '
                                             f'parse ({error!r})') from None
    if stream.count > len(body):
        raise DamagedFileError(file, offset, f'{Opcode(opcode).name.lower()} record is longer '
                                             'than its length field says')
    return record


def _chunk_records(file: pathlib.Path, offset: int, chunk: Chunk) -> Iterator:
    """The schemas, channels and messages inside a chunk, decompressed and CRC-checked."""
    try:
        if chunk.compression == 'zstd':
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == '':
            data = chunk.data
        else:
            import lz4.frame
            data = lz4.frame.decompress(chunk.data)
    except (ImportError, zstandard.ZstdError, RuntimeError, ValueError) as error:
        raise DamagedFileError(file, offset, f'chunk does not decompress ({error!r})') from None
    if len(data) != chunk.uncompressed_size:
        raise DamagedFileError(file, offset, f'chunk holds {len(data)} bytes, its record says '
                                             f'{chunk.uncompressed_size}')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise DamagedFileError(file, offset, 'chunk fails its CRC')
    position = 0
    while position < len(data):
        if position + _RECORD_HEAD.size > len(data):
            raise DamagedFileError(file, offset, 'chunk ends inside a record header')
        opcode, length = _RECORD_HEAD.unpack_from(data, position)
        end = position + _RECORD_HEAD.size + length
        if opcode not in _CHUNK_RECORD_TYPES or end > len(data):
            raise DamagedFileError(file, offset, f'chunk holds a damaged record at its byte {position}')
        yield _parse(file, offset, opcode, data[position + _RECORD_HEAD.size:end])
        position = end


class _Scanner:
    """The records of one .mcap file in order, read sequentially (files without summary).

    Yields Schema, Channel, Message and Metadata records (chunks opened) and a Footer at the
    end of a closed file. A file that simply ends after a whole record (a writer killed between
    writes) is read to its end. On anything else DamagedFileError is raised, or, with
    `salvage`, scanning stops there and `damage` holds the error.
    """

    def __init__(self, file: pathlib.Path, salvage: bool = False):
        self.file = file
        self.salvage = salvage
        self.damage: DamagedFileError | None = None
        self.closed = False

    def records(self) -> Iterator:
        try:
            yield from self._records()
        except DamagedFileError as error:
            if not self.salvage:
                raise
            self.damage = error

    def _records(self) -> Iterator:
        file = self.file
        size = os.path.getsize(file)
        with open(file, 'rb') as stream:
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise DamagedFileError(file, 0, 'not an MCAP file (it does not start with the MCAP '
                                                'magic bytes)' if size else 'empty file, not an MCAP file')
            offset = len(MCAP_MAGIC)
            while offset < size:
                head = stream.read(_RECORD_HEAD.size)
                if len(head) < _RECORD_HEAD.size:
                    raise DamagedFileError(file, offset, 'the file ends inside a record header: it was cut')
                opcode, length = _RECORD_HEAD.unpack(head)
                if opcode not in _RECORD_TYPES:
                    raise DamagedFileError(file, offset, f'no MCAP record here (opcode 0x{opcode:02x})')
                if offset == len(MCAP_MAGIC) and opcode != Opcode.HEADER:
                    raise DamagedFileError(file, offset, 'the first record is not an MCAP header')
                left = size - offset - _RECORD_HEAD.size
                if length > left:
                    raise DamagedFileError(file, offset, f'the file ends inside a {Opcode(opcode).name.lower()} '
                                                         f'record ({length} bytes, {left} left): it was cut')
                record = _parse(file, offset, opcode, stream.read(length))
                if isinstance(record, Chunk):
                    yield from _chunk_records(file, offset, record)
                elif isinstance(record, (Schema, Channel, Message, Metadata)):
                    yield record
                offset += _RECORD_HEAD.size + length
                if isinstance(record, Footer):
                    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                        raise DamagedFileError(file, offset, 'no MCAP magic after the footer: it was cut')
                    offset += len(MCAP_MAGIC)
                    if offset != size:
                        raise DamagedFileError(file, offset, f'{size - offset} bytes after the end of the file')
                    self.closed = True
                    yield record
                    return


def bag_files(path: os.PathLike | str) -> list[pathlib.Path]:
    """The .mcap files of a bag directory (in split order) or [path] for a bare .mcap file."""
    path = pathlib.Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f'{path} is neither a bag directory nor an .mcap file')
    found = list(path.glob('*.mcap'))
    listed: list[pathlib.Path] = []
    metadata = read_metadata(path)
    if metadata:
        listed = [path / pathlib.PurePath(p).name for p in metadata.get('relative_file_paths', [])]
        listed = [p for p in listed if p.exists()]

    def order(p: pathlib.Path):
        match = _FILE_INDEX.search(p.name)
        return (int(match.group(1)) if match else -1, p.name)

    files = listed + sorted((p for p in found if p not in listed), key=order)
    if not files:
        raise BagError(f'no .mcap file in {path}')
    return files


def read_metadata(path: os.PathLike | str) -> dict | None:
    """`rosbag2_bagfile_information` of a bag directory, or None if it has no metadata.yaml."""
    file = pathlib.Path(path) / METADATA_FILE
    if not file.exists():
        return None
    try:
        data = yaml.safe_load(file.read_text(encoding='utf-8'))
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise BagError(f'{file} is not valid YAML: {error}') from None
    if not isinstance(data, dict) or not isinstance(data.get('rosbag2_bagfile_information'), dict):
        raise BagError(f'{file} has no rosbag2_bagfile_information')
    return data['rosbag2_bagfile_information']


def has_summary(file: os.PathLike | str) -> bool:
    """True when an .mcap file was closed whole (footer and summary present)."""
    try:
        with open(file, 'rb') as stream:
            return SeekingReader(stream).get_summary() is not None
    except (OSError, *_READ_ERRORS):
        return False


@dataclasses.dataclass
class FileCheck:
    """One file of a bag: closed whole (summary) or not; messages read from an unclosed one."""

    path: pathlib.Path
    closed: bool
    messages: int | None = None


@dataclasses.dataclass
class BagCheck:
    """What check_bag found: the files, and warnings about what is readable but incomplete."""

    files: list[FileCheck]
    warnings: list[str]


def check_bag(path: os.PathLike | str) -> BagCheck:
    """Check that every file of a bag can be read to its end; raise BagError if not.

    Closed files (footer and summary) are checked through their summary; files that were
    not closed are scanned record by record (DamagedFileError at the first damage).
    Warnings: files not closed (read by scanning: a killed recorder), a bag directory
    without metadata.yaml.
    """
    path = pathlib.Path(path)
    files = bag_files(path)
    checks: list[FileCheck] = []
    warnings: list[str] = []
    if path.is_dir() and read_metadata(path) is None:
        warnings.append(f'{path} has no {METADATA_FILE} (the recorder did not close the bag)')
    for file in files:
        if has_summary(file):
            checks.append(FileCheck(file, True))
            continue
        scanner = _Scanner(file)
        count = sum(1 for record in scanner.records() if isinstance(record, Message))
        checks.append(FileCheck(file, scanner.closed, count))
        if not scanner.closed:
            warnings.append(f'{file} was not closed (recorder killed or power lost): read by '
                            f'scanning, {count} messages up to its end; `capsubot recover '
                            f'{path}` makes it whole')
    return BagCheck(checks, warnings)


def _topic_from_channel(channel: Channel, schema: Schema | None) -> TopicMetadata:
    return TopicMetadata(
        name=channel.topic,
        type=schema.name if schema else '',
        offered_qos_profiles=parse_qos_profiles(channel.metadata.get('offered_qos_profiles')),
        type_description_hash=channel.metadata.get('topic_type_hash', ''),
        serialization_format=channel.message_encoding)


class _FileReader:
    """Messages, schemas and channels of one .mcap file, closed whole or not."""

    def __init__(self, file: pathlib.Path):
        self.file = file
        self.complete = has_summary(file)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        if self.complete:
            with open(file, 'rb') as stream:
                summary = SeekingReader(stream).get_summary()
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
        else:
            for record in _Scanner(file).records():
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record

    def topics(self) -> list[TopicMetadata]:
        return [_topic_from_channel(c, self.schemas.get(c.schema_id)) for c in self.channels.values()]

    def messages(self, topics: set[str] | None, start_time: int | None,
                 end_time: int | None) -> Iterator[BagMessage]:
        def wanted(channel: Channel, log_time: int) -> bool:
            return ((topics is None or channel.topic in topics)
                    and (start_time is None or log_time >= start_time)
                    and (end_time is None or log_time < end_time))

        def make(channel: Channel, message: Message) -> BagMessage:
            schema = self.schemas.get(channel.schema_id)
            return BagMessage(channel.topic, schema.name if schema else '', message.log_time,
                              message.publish_time, bytes(message.data))

        if self.complete:
            with open(self.file, 'rb') as stream:
                reader = SeekingReader(stream, validate_crcs=True)
                iterator = reader.iter_messages(
                    topics=list(topics) if topics is not None else None,
                    starting_at=start_time, ending_before=end_time, log_time_order=True)
                while True:
                    try:
                        _, channel, message = next(iterator)
                    except StopIteration:
                        return
                    except _READ_ERRORS as error:
                        raise DamagedFileError(self.file, stream.tell(),
                                               f'damaged data ({error!r})') from None
                    yield make(channel, message)
        channels: dict[int, Channel] = {}
        for record in _Scanner(self.file).records():
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None and wanted(channel, record.log_time):
                    yield make(channel, record)


def read_topics(path: os.PathLike | str) -> list[TopicMetadata]:
    """Topics of a bag (directory or bare .mcap), from the channels of its files, first file first."""
    seen: dict[str, TopicMetadata] = {}
    for file in bag_files(path):
        for topic in _FileReader(file).topics():
            seen.setdefault(topic.name, topic)
    return list(seen.values())


def read_messages(path: os.PathLike | str, topics: Iterable[str] | None = None,
                  start_time: int | None = None, end_time: int | None = None) -> Iterator[BagMessage]:
    """Messages of a bag in log-time order per file, files in order; times in ns, end exclusive.

    Works on closed bags, bare .mcap files and files a killed recorder left; raises
    DamagedFileError on a file that cannot be read to its end (see module docstring).
    """
    wanted = set(topics) if topics is not None else None
    for file in bag_files(path):
        yield from _FileReader(file).messages(wanted, start_time, end_time)


def message_definitions(path: os.PathLike | str) -> dict[str, str]:
    """Schema text per message type stored in a bag."""
    found: dict[str, str] = {}
    for file in bag_files(path):
        for schema in _FileReader(file).schemas.values():
            found.setdefault(schema.name, schema.data.decode('utf-8'))
    return found


@dataclasses.dataclass
class _Salvage:
    """What an unclosed or damaged file still holds, in order, and where its damage is."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    damage: DamagedFileError | None


def _salvage(file: pathlib.Path) -> _Salvage:
    scanner = _Scanner(file, salvage=True)
    schemas_by_id: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for record in scanner.records():
        if isinstance(record, Schema):
            schemas_by_id[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
    return _Salvage(schemas_by_id, channels, scanner.damage)


def _salvaged_messages(file: pathlib.Path) -> Iterator[tuple[Channel, Message]]:
    channels: dict[int, Channel] = {}
    for record in _Scanner(file, salvage=True).records():
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in channels:
            yield channels[record.channel_id], record


def _rewrite_whole(file: pathlib.Path, topics: Mapping[str, TopicMetadata],
                   definitions: Mapping[str, str]) -> None:
    """Rewrite an unclosed or damaged file, closed whole, with every message before its end or
    its damage."""
    temporary = file.with_name(file.name + '.recovering')
    schema_ids: dict[str, int] = {}
    channel_ids: dict[str, int] = {}
    with open(temporary, 'wb') as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=LIBRARY)
        writer.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})
        for channel, message in _salvaged_messages(file):
            if channel.topic not in channel_ids:
                topic = topics[channel.topic]
                if topic.type not in schema_ids:
                    schema_ids[topic.type] = writer.register_schema(
                        topic.type, 'ros2msg', definitions[topic.type].encode('utf-8'))
                channel_ids[channel.topic] = writer.register_channel(
                    channel.topic, 'cdr', schema_ids[topic.type],
                    {'offered_qos_profiles': dump_qos_profiles(topic.offered_qos_profiles),
                     'topic_type_hash': topic.type_description_hash})
            writer.add_message(channel_ids[channel.topic], message.log_time, message.data,
                               message.publish_time)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    temporary.replace(file)


def recover(path: os.PathLike | str) -> dict:
    """Make a hard-killed or damaged bag whole: rewrite the files that were not closed (or are
    cut or damaged) with every message before their end or damage, then write metadata.yaml.

    Files already whole are left as they are. Returns the new `rosbag2_bagfile_information`
    with, under 'recovered', what was done per file.
    """
    path = pathlib.Path(path)
    if not path.is_dir():
        raise BagError(f'{path} is not a bag directory')
    files = bag_files(path)
    topics: dict[str, TopicMetadata] = {}
    definitions: dict[str, str] = {}
    salvages: dict[pathlib.Path, _Salvage] = {}
    for file in files:
        if has_summary(file):
            reader = _FileReader(file)
            found_schemas, found_channels = reader.schemas, reader.channels
        else:
            salvages[file] = salvage = _salvage(file)
            found_schemas, found_channels = salvage.schemas, salvage.channels
        for schema in found_schemas.values():
            definitions.setdefault(schema.name, schema.data.decode('utf-8'))
        for channel in found_channels.values():
            topics.setdefault(channel.topic, _topic_from_channel(channel, found_schemas.get(channel.schema_id)))
    previous = read_metadata(path) if (path / METADATA_FILE).exists() else None
    bag = BagWriter(path)
    bag._topics = dict(topics)
    bag._counts = {name: 0 for name in topics}
    if previous and previous.get('custom_data'):
        bag.custom_data = dict(previous['custom_data'])
    report = []
    for file in files:
        salvage = salvages.get(file)
        if salvage is not None:
            _rewrite_whole(file, topics, definitions)
            report.append({'file': file.name, 'rewritten': True,
                           'damage': None if salvage.damage is None else str(salvage.damage)})
        else:
            report.append({'file': file.name, 'rewritten': False, 'damage': None})
        stats = _FileStats(file)
        for message in _FileReader(file).messages(None, None, None):
            stats.message_count += 1
            stats.start = min(stats.start, message.log_time)
            stats.end = max(stats.end, message.log_time)
            bag._counts[message.topic] = bag._counts.get(message.topic, 0) + 1
        bag._files.append(stats)
    bag._write_metadata_file()
    return {**bag.metadata(), 'recovered': report}
