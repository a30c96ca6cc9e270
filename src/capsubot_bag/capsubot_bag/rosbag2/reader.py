"""Reading a bag: its files in order, topics, schema texts and messages, from closed files through
their summary and from files a killed recorder left by scanning their records."""
from __future__ import annotations

import dataclasses
import fcntl
import os
import pathlib
import re
from collections.abc import Iterable, Iterator

from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema

from .errors import BagError, DamagedFileError
from .metadata import TopicMetadata, read_metadata
from .qos import parse_qos_profiles
from .scanner import READ_ERRORS, Scanner

_FILE_INDEX = re.compile(r'_(\d+)\.mcap$')


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One stored message: topic, type, log (receive) and publish time in ns, CDR bytes, and the
    publisher's sequence number as recorded (modulo 2**32; 0 when the recorder did not store it)."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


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



def being_written(file: os.PathLike | str) -> bool:
    """True while a writer holds the file open (its exclusive flock: a recorder still running);
    False for a closed file or one a killed writer left."""
    try:
        fd = os.open(file, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


def has_summary(file: os.PathLike | str) -> bool:
    """True when an .mcap file was closed whole (footer and summary present)."""
    try:
        with open(file, 'rb') as stream:
            return SeekingReader(stream).get_summary() is not None
    except (OSError, *READ_ERRORS):
        return False



def topic_from_channel(channel: Channel, schema: Schema | None) -> TopicMetadata:
    """The topic an MCAP channel (and its schema) records."""
    return TopicMetadata(
        name=channel.topic,
        type=schema.name if schema else '',
        offered_qos_profiles=parse_qos_profiles(channel.metadata.get('offered_qos_profiles')),
        type_description_hash=channel.metadata.get('topic_type_hash', ''),
        serialization_format=channel.message_encoding)


class FileReader:
    """Messages, schemas and channels of one .mcap file, closed whole or not."""

    def __init__(self, file: pathlib.Path):
        self.file = file
        self.complete = has_summary(file)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        if self.complete:
            with open(file, 'rb') as stream:
                summary = SeekingReader(stream).get_summary()
            assert summary is not None  # has_summary() read it
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
        else:
            for record in Scanner(file).records():
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record

    def topics(self) -> list[TopicMetadata]:
        return [topic_from_channel(c, self.schemas.get(c.schema_id)) for c in self.channels.values()]

    def messages(self, topics: set[str] | None, start_time: int | None,
                 end_time: int | None) -> Iterator[BagMessage]:
        def wanted(channel: Channel, log_time: int) -> bool:
            return ((topics is None or channel.topic in topics)
                    and (start_time is None or log_time >= start_time)
                    and (end_time is None or log_time < end_time))

        def make(channel: Channel, message: Message) -> BagMessage:
            schema = self.schemas.get(channel.schema_id)
            return BagMessage(channel.topic, schema.name if schema else '', message.log_time,
                              message.publish_time, bytes(message.data), message.sequence)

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
                    except READ_ERRORS as error:
                        raise DamagedFileError(self.file, stream.tell(),
                                               f'damaged data ({error!r})') from None
                    yield make(channel, message)
        channels: dict[int, Channel] = {}
        for record in Scanner(self.file).records():
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                recorded = channels.get(record.channel_id)
                if recorded is not None and wanted(recorded, record.log_time):
                    yield make(recorded, record)


def read_topics(path: os.PathLike | str) -> list[TopicMetadata]:
    """Topics of a bag (directory or bare .mcap), from the channels of its files, first file first."""
    seen: dict[str, TopicMetadata] = {}
    for file in bag_files(path):
        for topic in FileReader(file).topics():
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
        yield from FileReader(file).messages(wanted, start_time, end_time)


def message_definitions(path: os.PathLike | str) -> dict[str, str]:
    """Schema text per message type stored in a bag."""
    found: dict[str, str] = {}
    for file in bag_files(path):
        for schema in FileReader(file).schemas.values():
            found.setdefault(schema.name, schema.data.decode('utf-8'))
    return found

