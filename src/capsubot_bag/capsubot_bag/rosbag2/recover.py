"""recover: make a bag whole after its recorder was killed hard or a file was damaged."""
from __future__ import annotations

import dataclasses
import os
import pathlib
from collections.abc import Iterator, Mapping

from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from .errors import BagError, DamagedFileError
from .metadata import (
    METADATA_FILE,
    ROS_DISTRO,
    FileStats,
    TopicMetadata,
    bag_information,
    read_metadata,
    write_metadata_file,
)
from .qos import dump_qos_profiles
from .reader import FileReader, bag_files, has_summary, topic_from_channel
from .scanner import Scanner
from .writer import LIBRARY, PROFILE


@dataclasses.dataclass
class _Salvage:
    """What an unclosed or damaged file still holds, in order, and where its damage is."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    damage: DamagedFileError | None


def _salvage(file: pathlib.Path) -> _Salvage:
    scanner = Scanner(file, salvage=True)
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
    for record in Scanner(file, salvage=True).records():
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
            reader = FileReader(file)
            found_schemas, found_channels = reader.schemas, reader.channels
        else:
            salvages[file] = salvaged = _salvage(file)
            found_schemas, found_channels = salvaged.schemas, salvaged.channels
        for schema in found_schemas.values():
            definitions.setdefault(schema.name, schema.data.decode('utf-8'))
        for channel in found_channels.values():
            topics.setdefault(channel.topic, topic_from_channel(channel, found_schemas.get(channel.schema_id)))
    previous = read_metadata(path) if (path / METADATA_FILE).exists() else None
    custom_data = dict(previous['custom_data']) if previous and previous.get('custom_data') else {}
    counts = dict.fromkeys(topics, 0)
    file_stats = []
    report = []
    for file in files:
        salvage = salvages.get(file)
        if salvage is not None:
            _rewrite_whole(file, topics, definitions)
            report.append({'file': file.name, 'rewritten': True,
                           'damage': None if salvage.damage is None else str(salvage.damage)})
        else:
            report.append({'file': file.name, 'rewritten': False, 'damage': None})
        stats = FileStats(file)
        for message in FileReader(file).messages(None, None, None):
            stats.message_count += 1
            stats.start = min(stats.start, message.log_time)
            stats.end = max(stats.end, message.log_time)
            counts[message.topic] = counts.get(message.topic, 0) + 1
        file_stats.append(stats)
    information = bag_information(topics.values(), counts, file_stats, custom_data)
    write_metadata_file(path, information)
    return {**information, 'recovered': report}
