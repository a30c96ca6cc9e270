"""ros2msg schema text and RIHS01 type hashes of installed message types (no rclpy).

`message_definition('capsubot_msgs/msg/Tracking')` returns the text that
rosbag2 (Jazzy, `LocalMessageDefinitionSource::get_full_text`) stores as the
MCAP schema of a topic: the type's own `.msg` file as installed, followed, for
every type it depends on (recursively, each once, in rosbag2's order), by a
line of 80 '=' characters, a line `MSG: pkg/Type` and that type's `.msg` text.
Readers such as mcap-ros2-support, rosbags and Foxglove decode messages from it.

The `.msg` files are looked up in `share/<pkg>/msg/` of the ament prefixes
(AMENT_PREFIX_PATH), the RIHS01 hash in the `<Type>.json` type description that
rosidl installs next to it.
"""
from __future__ import annotations

import functools
import json
import os
import pathlib
import re

SEPARATOR = '=' * 80

# The field-type pattern rosbag2 uses to find dependencies in .msg text: the
# first word of a line, an optional array suffix, then white space.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'})
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')


class SchemaNotFoundError(LookupError):
    """No installed interface file for a message type."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """('pkg', 'msg', 'Type') from 'pkg/msg/Type' or 'pkg/Type'."""
    match = _TYPE_NAME.match(type_name)
    if not match:
        raise ValueError(f"type name {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'")
    package, namespace, name = match.groups()
    return package, namespace or 'msg', name


def _prefixes() -> list[pathlib.Path]:
    return [pathlib.Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def package_share_directory(package: str) -> pathlib.Path:
    """share/<package> of the first ament prefix that has it (as ament_index does)."""
    for prefix in _prefixes():
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        share = prefix / 'share' / package
        if marker.exists() and share.is_dir():
            return share
    for prefix in _prefixes():
        share = prefix / 'share' / package
        if share.is_dir():
            return share
    raise SchemaNotFoundError(f'package {package!r} not found in AMENT_PREFIX_PATH')


def interface_file(type_name: str, extension: str = '.msg') -> pathlib.Path:
    """Installed interface file of a type, e.g. share/std_msgs/msg/Header.msg."""
    package, namespace, name = split_type_name(type_name)
    path = package_share_directory(package) / namespace / f'{name}{extension}'
    if not path.is_file():
        raise SchemaNotFoundError(f'no {extension} file for {type_name!r} (looked for {path})')
    return path


@functools.cache
def _msg_text(type_name: str) -> str:
    return interface_file(type_name).read_text(encoding='utf-8')


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as `pkg/Type`, sorted like rosbag2's std::set."""
    found: set[str] = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(found)


@functools.cache
def message_definition(type_name: str) -> str:
    """Full ros2msg schema text of `type_name` ('pkg/msg/Type'), dependencies included."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f'definition of {type_name!r} nests deeper than 50 levels')
        package, _, _ = split_type_name(name)
        text = _msg_text(name)
        result = text
        for dependency in dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                result += f'\n{SEPARATOR}\nMSG: {dependency}\n' + append(dependency, depth - 1)
        return result

    return append(type_name, 50)


@functools.cache
def type_hash(type_name: str) -> str | None:
    """RIHS01 hash of a type from its installed type description, or None if unknown."""
    package, namespace, name = split_type_name(type_name)
    try:
        path = interface_file(type_name, '.json')
    except SchemaNotFoundError:
        return None
    try:
        description = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return None
    full_name = f'{package}/{namespace}/{name}'
    for entry in description.get('type_hashes', []):
        if entry.get('type_name') == full_name:
            return entry.get('hash_string')
    return None
