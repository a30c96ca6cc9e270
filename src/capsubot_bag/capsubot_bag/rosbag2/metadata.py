"""metadata.yaml of a bag (rosbag2_bagfile_information, version 9) and the records it lists:
topics, files, message counts; YAML written the way yaml-cpp (rosbag2) writes it."""
from __future__ import annotations

import dataclasses
import os
import pathlib
from collections.abc import Iterable, Mapping, Sequence

import yaml

from .errors import BagError

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
STORAGE_IDENTIFIER = 'mcap'
TIME_MAX = 2 ** 63 - 1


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


def dump_yaml(data) -> str:
    """The YAML text of `data` as yaml-cpp writes it (rosbag2's metadata.yaml and QoS texts)."""
    return yaml.dump(data, Dumper=_YamlCppDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=2 ** 31 - 1)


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


@dataclasses.dataclass
class FileStats:
    """One file of a bag as metadata.yaml lists it: its path, message count and log-time span (ns)."""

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


def bag_information(topics: Iterable[TopicMetadata], counts: Mapping[str, int], files: Sequence[FileStats],
                    custom_data: Mapping[str, str]) -> dict:
    """The `rosbag2_bagfile_information` mapping of metadata.yaml: the topics with their message
    counts (topic name -> count), the files in order and the user's custom_data."""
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
            {'topic_metadata': topic.as_yaml_dict(), 'message_count': counts[topic.name]}
            for topic in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path.name for f in files],
        'files': [f.as_yaml_dict() for f in files],
        'custom_data': {str(k): str(v) for k, v in custom_data.items()} or None,
        'ros_distro': ROS_DISTRO,
    }


def write_metadata_file(bag: pathlib.Path, information: Mapping) -> None:
    """Write <bag>/metadata.yaml whole (a temporary file, fsynced, renamed over it)."""
    target = bag / METADATA_FILE
    temporary = target.with_suffix('.yaml.tmp')
    with open(temporary, 'w', encoding='utf-8') as stream:
        stream.write(dump_yaml({'rosbag2_bagfile_information': information}))
        stream.flush()
        os.fsync(stream.fileno())
    temporary.replace(target)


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
