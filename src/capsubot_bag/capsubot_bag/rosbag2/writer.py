"""BagWriter: writes a rosbag2 MCAP bag (see the package docstring for the layout and durability).

Not thread-safe: use one thread (the recorder's writer thread).
"""
from __future__ import annotations

import dataclasses
import fcntl
import os
import pathlib
from typing import BinaryIO, cast

from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as MCAP_VERSION

from .. import schemas
from .errors import BagError
from .metadata import ROS_DISTRO, FileStats, TopicMetadata, bag_information, dump_yaml, write_metadata_file
from .qos import dump_qos_profiles

PROFILE = 'ros2'
LIBRARY = f'capsubot_bag 0.1.0; mcap-python/{MCAP_VERSION}'
DEFAULT_CHUNK_SIZE = 768 * 1024
"""Bytes of uncompressed messages per chunk: the C++ mcap writer's default, as rosbag2 uses."""
MIN_SPLIT_SIZE = 1024
"""Smallest max_bag_size rosbag2's MCAP plugin accepts (bytes)."""


SEQUENCE_MODULO = 2 ** 32
"""MCAP stores a message's sequence number in 32 bits (the publisher's 64-bit count modulo this)."""


class _DurableFile:
    """A new file written only in whole pieces: writes are buffered and handed to the OS on
    flush(), all of it; sync() fsyncs. (The mcap writer needs write, tell and flush.)

    While open the file holds an exclusive advisory lock (flock), which readers test to
    tell a file still being written from one a killed writer left (reader.being_written)."""

    def __init__(self, path: pathlib.Path):
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise BagError(f'{path} already exists') from None
        fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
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
        self._files: list[FileStats] = []
        self._stream: _DurableFile | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._head_size = 0
        self._closed = False

    # -- lifecycle -------------------------------------------------------
    def open(self) -> BagWriter:
        """Create the directory and the first file (its header and metadata record on disk)."""
        if self._writer is not None or self._closed:
            raise BagError(f'bag {self.path} already opened')
        if self.path.exists():
            raise BagError(f'output {self.path} already exists; choose a new bag name')
        self.path.mkdir(parents=True)
        self._start_file()
        return self

    def __enter__(self) -> BagWriter:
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

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """Store one CDR message of an added topic; times in ns (publish time defaults to log
        time); `sequence`: the publisher's sequence number of the message (MCAP stores it modulo
        2**32; 0: not known, as rosbag2 writes it), from which readers locate lost messages."""
        stream, writer = self._open_file()
        if topic not in self._topics:
            raise BagError(f'topic {topic} was not added to the bag')
        current = self._files[-1]
        if current.message_count and self._should_split(current, log_time):
            self._split()
            stream, writer = self._open_file()
            current = self._files[-1]
        position = stream.tell()
        writer.add_message(self._channel_ids[topic], log_time, data,
                           log_time if publish_time is None else publish_time,
                           sequence=int(sequence) % SEQUENCE_MODULO)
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
        if self.is_open:
            stream, writer = self._open_file()
            writer.flush()
            if sync:
                stream.sync()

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
        return bag_information(self._topics.values(), self._counts, self._files, self.custom_data)

    # -- internals -------------------------------------------------------
    def _open_file(self) -> tuple[_DurableFile, Writer]:
        """The current file and its MCAP writer; BagError when the bag is not open."""
        if self._stream is None or self._writer is None:
            raise BagError(f'bag {self.path} is not open')
        return self._stream, self._writer

    def _should_split(self, current: FileStats, log_time: int) -> bool:
        if self.max_bag_size and self._open_file()[0].tell() - self._head_size >= self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns and log_time - current.start >= self.max_bag_duration_ns)

    def _metadata_record(self) -> dict[str, str]:
        return {'ROS_DISTRO': ROS_DISTRO,
                'serialized_metadata': dump_yaml(self.metadata()).rstrip('\n')}

    def _start_file(self) -> None:
        index = len(self._files)
        path = self.path / f'{self.path.name}_{index}.mcap'
        stream = _DurableFile(path)
        # The mcap writer needs only write, tell and flush of its output.
        writer = Writer(cast(BinaryIO, stream), chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._stream, self._writer = stream, writer
        writer.start(profile=PROFILE, library=LIBRARY)
        self._files.append(FileStats(path))
        self._schema_ids = {}
        self._channel_ids = {}
        writer.add_metadata('rosbag2', self._metadata_record())
        for name in self._topics:
            self._register_channel(name)
        stream.flush()
        stream.sync()
        self._head_size = stream.tell()  # header and metadata record: not counted for a split

    def _finish_file(self) -> None:
        stream, writer = self._open_file()
        writer.add_metadata('rosbag2', self._metadata_record())
        writer.finish()
        stream.close()
        self._writer = None
        self._stream = None

    def _split(self) -> None:
        self._finish_file()
        self._write_metadata_file()
        self._start_file()

    def _register_channel(self, name: str) -> int:
        writer = self._open_file()[1]
        topic = self._topics[name]
        schema_id = self._schema_ids.get(topic.type)
        if schema_id is None:
            schema_id = writer.register_schema(
                topic.type, 'ros2msg', self._definitions[topic.type].encode('utf-8'))
            self._schema_ids[topic.type] = schema_id
        metadata = {'offered_qos_profiles': dump_qos_profiles(topic.offered_qos_profiles),
                    'topic_type_hash': topic.type_description_hash}
        channel_id = writer.register_channel(name, 'cdr', schema_id, metadata)
        self._channel_ids[name] = channel_id
        return channel_id

    def _write_metadata_file(self) -> None:
        write_metadata_file(self.path, self.metadata())
