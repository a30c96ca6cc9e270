"""Command-line and parameter-file checks every capsubot node runs (no rclpy import).

rclpy silently ignores a parameter override that names no declared parameter
(`max_volts: 5.0` instead of `max_voltage`) and a parameter file whose
sections match no node (`driver:` instead of `driver_node:`). On a rig with a
real supply that means running against limits nobody intended, so every node
calls `check_node_parameters(node)` after declaring its parameters: it raises
`ParameterFileError` (a ValueError, which the nodes report before exiting)
naming the file, the section and the unknown name, with the closest declared
names as a hint.

`exit_if_help(argv, ...)` lets `ros2 run <pkg> <node> --help` print what the
node does and its parameters and exit 0 instead of starting the node.
"""
from __future__ import annotations

import difflib
import pathlib
import sys
from typing import Iterable, Sequence

ROS_ARGS_BEGIN = '--ros-args'
ROS_ARGS_END = '--'
# ROS arguments that take a value (rcl_arguments), so the value is not mistaken for a flag.
_WITH_VALUE = {'-r', '--remap', '-p', '--param', '--params-file', '--log-level',
               '--log-config-file', '-e', '--enclave', '--log-file-name'}


class ParameterFileError(ValueError):
    """A parameter file or override that would be silently ignored; the message says why."""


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


def parameter_files(argv: Sequence[str]) -> list[str]:
    """The `--params-file` paths among the ROS arguments, in order."""
    _, ros = split_ros_arguments(argv)
    return [ros[i + 1] for i, token in enumerate(ros[:-1]) if token == '--params-file']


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


def file_sections(path: str | pathlib.Path) -> list[str]:
    """Top-level section names of a ROS parameter file; ParameterFileError if it is not one."""
    import yaml
    file = pathlib.Path(path)
    try:
        content = yaml.safe_load(file.read_text())
    except OSError as error:
        raise ParameterFileError(f'parameter file {file}: cannot be read ({error.strerror})') from None
    except yaml.YAMLError as error:
        raise ParameterFileError(f'parameter file {file}: not valid YAML ({error})') from None
    if content is None:
        return []
    if not isinstance(content, dict):
        raise ParameterFileError(f'parameter file {file}: expected sections "<node name>: '
                                 f'ros__parameters: ..." at the top, got a {type(content).__name__}')
    return [str(key) for key in content]


def check_parameter_files(node_fqn: str, files: Iterable[str]) -> None:
    """Refuse a parameter file with no section that applies to `node_fqn`."""
    for path in files:
        sections = file_sections(path)
        if not any(section_matches(s, node_fqn) for s in sections):
            name = node_fqn.rsplit('/', 1)[-1]
            raise ParameterFileError(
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


def check_node_parameters(node, argv: Sequence[str] | None = None) -> None:
    """Raise ParameterFileError for overrides naming no declared parameter, or a parameter
    file (`--params-file` in `argv`, default sys.argv) with no section for this node.

    `node` is an rclpy Node whose parameters are all declared; its overrides
    (files, `-p`, launch) are those rcl matched to this node.
    """
    argv = sys.argv if argv is None else argv
    check_parameter_files(node.get_fully_qualified_name(), parameter_files(argv))
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    unknown = [name for name in overrides if not node.has_parameter(name)]
    if unknown:
        declared = [name for name in node._parameters] if hasattr(node, '_parameters') else []
        raise ParameterFileError(
            f'unknown parameter(s) for {node.get_fully_qualified_name()}: '
            f'{"; ".join(unknown_names(unknown, declared))}; nothing was started '
            '(a misspelt name would silently keep the default)')


def wants_help(argv: Sequence[str]) -> bool:
    """True when -h/--help is among the arguments outside `--ros-args`."""
    plain, _ = split_ros_arguments(argv)
    return any(token in ('-h', '--help') for token in plain)


def help_text(executable: str, summary: str,
              parameters: Iterable[tuple[str, object, str]] = ()) -> str:
    """Usage, what the node does, and its parameters (name, default, description)."""
    lines = [f'usage: {executable} [--ros-args [-p NAME:=VALUE] [--params-file FILE] '
             '[-r __node:=NAME] ...]', '', summary.strip(), '']
    parameters = list(parameters)
    if parameters:
        lines.append('parameters (name, default: description):')
        for name, default, description in parameters:
            lines.append(f'  {name} ({default!r}): {description}')
        lines.append('')
    lines.append('A parameter file needs a section for this node (or /**); an unknown '
                 'parameter name is refused.')
    return '\n'.join(lines) + '\n'


def exit_if_help(argv: Sequence[str], executable: str, summary: str,
                 parameters: Iterable[tuple[str, object, str]] = ()) -> None:
    """Print `help_text` and exit 0 when asked for help; otherwise return at once."""
    if wants_help(argv):
        sys.stdout.write(help_text(executable, summary, parameters))
        sys.stdout.flush()
        raise SystemExit(0)
