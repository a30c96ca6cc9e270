"""Which parameters the command line gives a node, and the checks every node runs on them
(no rclpy import).

rclpy silently ignores a parameter override that names no declared parameter
(`max_volts: 5.0` instead of `max_voltage`) and a parameter file whose sections match no
node (`driver:` instead of `driver_node:`). On a rig with a real supply that means running
against limits nobody intended, so every node refuses both (`check_given_parameters`), and
a name the suite retired (`cmd_timeout`) with its new name as the hint.

What the node was given is read from the ROS arguments themselves (`--params-file FILE`
and `-p NAME:=VALUE` inside `--ros-args ... --`), which is what `ros2 run`, launch_ros
(its parameter dicts become temporary files) and `capsubot up` pass, with rcl's rules:
a file's top-level section applies when it matches the node's fully qualified name
(`section_matches`: `*` one namespace segment, `**` any number), nested mappings under
`ros__parameters` are dotted names (`model: {M: 0.2}` is `model.M`), `-p` applies to every
node unless prefixed `NODE:NAME:=VALUE`. This replaces reading rclpy's private
`Node._parameter_overrides`: the same information, from public input.
"""
from __future__ import annotations

import dataclasses
import difflib
import pathlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .parameters import ParameterError, ParameterTable

ROS_ARGS_BEGIN = '--ros-args'
ROS_ARGS_END = '--'
# ROS arguments that take a value (rcl_arguments), so the value is not mistaken for a flag.
_WITH_VALUE = {'-r', '--remap', '-p', '--param', '--params-file', '--log-level',
               '--log-config-file', '-e', '--enclave', '--log-file-name'}


def split_ros_arguments(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(arguments outside `--ros-args ... --`, ROS arguments), program name dropped."""
    plain: list[str] = []
    ros: list[str] = []
    inside = False
    tokens = list(argv[1:])
    index = 0
    while index < len(tokens):
        token = tokens[index]
        if token == ROS_ARGS_BEGIN:
            inside = True
        elif inside and token == ROS_ARGS_END:
            inside = False
        elif inside:
            ros.append(token)
            if token in _WITH_VALUE and index + 1 < len(tokens):
                index += 1
                ros.append(tokens[index])
        else:
            plain.append(token)
        index += 1
    return plain, ros


def _segments_match(pattern: list[str], name: list[str]) -> bool:
    """rcl's section matching: `*` one namespace segment, `**` zero or more."""
    if not pattern:
        return not name
    head, rest = pattern[0], pattern[1:]
    if head == '**':
        return any(_segments_match(rest, name[i:]) for i in range(len(name) + 1))
    if not name:
        return False
    if head == '*' or head == name[0]:
        return _segments_match(rest, name[1:])
    return False


def section_matches(section: str, node_fqn: str) -> bool:
    """True when a parameter-file section (`driver_node`, `/**`, `/ns/*`) applies to the node."""
    key = str(section).strip()
    if not key.startswith('/'):
        key = '/' + key
    return _segments_match([s for s in key.split('/') if s], [s for s in node_fqn.split('/') if s])


def _read_file(path: str | pathlib.Path):
    """The YAML content of a parameter file (a mapping or None); ParameterError if it is not one."""
    import yaml
    file = pathlib.Path(path)
    try:
        content = yaml.safe_load(file.read_text())
    except OSError as error:
        raise ParameterError(f'parameter file {file}: cannot be read ({error.strerror})') from None
    except yaml.YAMLError as error:
        raise ParameterError(f'parameter file {file}: not valid YAML ({error})') from None
    if content is not None and not isinstance(content, dict):
        raise ParameterError(f'parameter file {file}: expected sections "<node name>: '
                             f'ros__parameters: ..." at the top, got a {type(content).__name__}')
    return content


def file_sections(path: str | pathlib.Path) -> list[str]:
    """Top-level section names of a ROS parameter file; ParameterError if it is not one."""
    return [str(key) for key in _read_file(path) or {}]


def check_parameter_files(node_fqn: str, files: Iterable[str]) -> None:
    """Refuse a parameter file with no section that applies to `node_fqn`."""
    for path in files:
        sections = file_sections(path)
        if not any(section_matches(s, node_fqn) for s in sections):
            name = node_fqn.rsplit('/', 1)[-1]
            raise ParameterError(
                f'parameter file {path} has no section for node {node_fqn} (its sections: '
                f'{", ".join(sections) or "none"}); start the file with "{name}:" (the root '
                f'namespace), "/**/{name}:" (any namespace) or "/**:" (every node) followed by '
                '"ros__parameters:"')


def unknown_names(given: Iterable[str], declared: Iterable[str]) -> list[str]:
    """Descriptions of the names in `given` that are not in `declared`, with close matches."""
    declared = sorted(set(declared))
    problems = []
    for name in sorted(set(given) - set(declared)):
        close = difflib.get_close_matches(name, declared, n=2, cutoff=0.6)
        problems.append(name + (f' (did you mean {" or ".join(close)}?)' if close else ''))
    return problems




@dataclasses.dataclass(frozen=True)
class GivenParameter:
    """A parameter value the command line gives a node, and where it comes from."""

    name: str
    value: Any
    source: str  # 'parameter file F (section S)', '-p NAME:=VALUE' or 'the program'


def _flatten(mapping: Mapping, prefix: str = '') -> Iterable[tuple[str, Any]]:
    """rcl's parameter names of a `ros__parameters` mapping: nested keys joined by '.'."""
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            yield from _flatten(value, name + '.')
        else:
            yield name, value


def _yaml_value(text: str) -> Any:
    """A `-p` value as rcl reads it (YAML); the text itself when it is not valid YAML."""
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def given_parameters(argv: Sequence[str], node_fqn: str) -> dict[str, GivenParameter]:
    """The parameters the ROS arguments of `argv` give the node `node_fqn`: from each
    `--params-file` section that matches it and each `-p` that applies to it, later ones
    overriding earlier ones, as rcl applies them. ParameterError for a file that cannot be
    read or has no section for the node (check_parameter_files)."""
    _, ros = split_ros_arguments(argv)
    given: dict[str, GivenParameter] = {}
    node_name = node_fqn.rsplit('/', 1)[-1]
    for flag, argument in zip(ros[:-1], ros[1:], strict=False):
        if flag == '--params-file':
            check_parameter_files(node_fqn, [argument])
            for section, body in (_read_file(argument) or {}).items():
                if not section_matches(str(section), node_fqn) or not isinstance(body, dict):
                    continue
                for name, value in _flatten(body.get('ros__parameters') or {}):
                    given[name] = GivenParameter(name, value,
                                                 f'parameter file {argument} (section {section})')
        elif flag in ('-p', '--param') and ':=' in argument:
            target, text = argument.split(':=', 1)
            prefix, _, name = target.rpartition(':')
            if not prefix or prefix == node_name:
                given[name] = GivenParameter(name, _yaml_value(text), f'-p {argument}')
    return given


def check_given_values(table: ParameterTable, given: Mapping[str, GivenParameter]) -> None:
    """Before the node declares anything: ParameterError for a retired name (with its new
    name) or a value the table refuses (naming the parameter, what it allows and where the
    value came from)."""
    problems = []
    for item in given.values():
        retired = table.retired_name(item.name)
        if retired is not None:
            problems.append(retired.message(where=item.source))
            continue
        if item.name in table and item.value is not None:  # YAML null: rclpy's to judge
            problem = table[item.name].problem(_as_declared(table[item.name].type, item.value))
            if problem:
                problems.append(f'{problem} (from {item.source})')
    if problems:
        raise ParameterError('; '.join(problems) + '; nothing was started')


def _as_declared(type_name: str, value: Any) -> Any:
    """`value` as rcl types it where PyYAML differs: '1e3' is a double for rcl, text for
    PyYAML (YAML 1.1 wants a decimal point)."""
    if type_name == 'double' and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def check_unknown_names(node_fqn: str, given: Iterable[str], declared: Iterable[str]) -> None:
    """After the node declared its parameters: ParameterError for given names it did not
    declare (a misspelt name would silently keep the default), with close matches."""
    unknown = unknown_names(given, declared)
    if unknown:
        raise ParameterError(f'unknown parameter(s) for {node_fqn}: {"; ".join(unknown)}; '
                             'nothing was started (a misspelt name would silently keep the '
                             'default)')


def wants_help(argv: Sequence[str]) -> bool:
    """True when -h/--help is among the arguments outside `--ros-args`."""
    plain, _ = split_ros_arguments(argv)
    return any(token in ('-h', '--help') for token in plain)
