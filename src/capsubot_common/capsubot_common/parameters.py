"""The parameter spec tables of the suite's nodes and what each table gives (no rclpy import).

Every node keeps one `ParameterTable` of frozen `ParameterSpec`s (name, ROS type, default,
SI unit, description, an inclusive range for numbers or the choices of a string, read-only)
in a plain module of its package, so that `--help` and the generated docs/parameters.md read
it without starting ROS. From the table come:

* the rclpy declarations, with ParameterDescriptors (capsubot_common.ros_parameters);
* validation (`ParameterSpec.problem`): the type, the range (inclusive, with rclpy's own
  relative tolerance at the edges, so that both agree), the choices (rclpy does not enforce
  `additional_constraints`, this does); a bad value is refused with a message naming the
  parameter and what it allows;
* `help_text` for `<node> --help`, and `doc_rows` for the generated reference.

Dynamic defaults: `default_from` names the parameter whose value gives the default when the
node starts (sim_node's and controller_node's model.* come from `model_file`); `default` is
then the value without it (Table 1), which --help and the docs show.

Retired names (`RetiredName`): a table lists the names it had before the suite settled on one
name per idea; a parameter file or `-p` that uses one is refused with the new name as a hint,
never silently renamed (capsubot_common.node_args). `add_retired_option` does the same for a
command-line option of a `capsubot` subcommand.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

BOOL = 'bool'
INTEGER = 'integer'
DOUBLE = 'double'
STRING = 'string'
STRING_ARRAY = 'string[]'
TYPES = (BOOL, INTEGER, DOUBLE, STRING, STRING_ARRAY)
RELATIVE_TOLERANCE = 1e-6  # rclpy's Node.PARAM_REL_TOL for values on a range's edge


class ParameterError(ValueError):
    """A parameter value, file or override a node refuses; the message says why and what is
    allowed, and the node starts nothing."""


@dataclasses.dataclass(frozen=True)
class RetiredName:
    """A name a parameter (or command-line option) had before; refused with the new one."""

    old: str
    new: str
    note: str = ''

    def message(self, what: str = 'parameter', where: str = '') -> str:
        text = f"{what} '{self.old}' was renamed '{self.new}'"
        if self.note:
            text += f' ({self.note})'
        return text + (f': write {self.new} in {where}' if where else f': use {self.new}')


def add_retired_option(parser: argparse.ArgumentParser, retired: RetiredName) -> None:
    """A hidden option `retired.old` that ends the command with the usage error naming
    `retired.new` (argparse's exit code 2), so an old script fails with the hint."""
    class Refuse(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            parser.error(retired.message('option'))
    parser.add_argument(retired.old, action=Refuse, nargs='?', help=argparse.SUPPRESS)


def _number_text(value: float) -> str:
    return str(value) if isinstance(value, int) else f'{value:g}'


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One parameter of a node: see the module docstring."""

    name: str
    type: str
    default: Any
    unit: str
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    default_from: str = ''

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f'{self.name}: type {self.type!r} is not one of {TYPES}')
        if self.range is not None and self.type not in (INTEGER, DOUBLE):
            raise ValueError(f'{self.name}: only numbers have a range')
        if self.choices and self.type != STRING:
            raise ValueError(f'{self.name}: only strings have choices')
        if self.range is not None and not self.range[0] <= self.range[1]:
            raise ValueError(f'{self.name}: range {self.range} is empty')
        if self.type == STRING_ARRAY:
            object.__setattr__(self, 'default', list(self.default))
        problem = self.problem(self.default)
        if problem:
            raise ValueError(f'the default of {problem}')

    @property
    def is_number(self) -> bool:
        return self.type in (INTEGER, DOUBLE)

    def allowed(self) -> str:
        """What the parameter takes, in words: 'a double in 0.02 .. 10 s', 'one of sim, scpi'."""
        unit = f' {self.unit}' if self.unit else ''
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.range is not None:
            low, high = (_number_text(v) for v in self.range)
            kind = 'an integer' if self.type == INTEGER else 'a double'
            return f'{kind} in {low} .. {high}{unit}'
        return {BOOL: 'true or false', INTEGER: 'an integer', DOUBLE: f'a double{unit}',
                STRING: 'a string', STRING_ARRAY: 'a list of strings'}[self.type]

    def range_text(self) -> str:
        """The range or the choices, for tables ('' when any value of the type goes)."""
        if self.choices:
            return ', '.join(self.choices)
        if self.range is not None:
            return f'{_number_text(self.range[0])} .. {_number_text(self.range[1])}'
        return ''

    def problem(self, value: Any) -> str:
        """Why `value` is refused ('parameter NAME = VALUE: must be ...'), '' when it is fine."""
        if not self._has_type(value):
            if self.type == DOUBLE and isinstance(value, int) and not isinstance(value, bool):
                return (f'parameter {self.name} = {value!r}: must be {self.allowed()} '
                        f'(write {float(value)!r}: a double needs a decimal point)')
            return f'parameter {self.name} = {value!r}: must be {self.allowed()}'
        if self.type == DOUBLE and not math.isfinite(value):
            return f'parameter {self.name} = {value!r}: must be {self.allowed()}'
        if self.range is not None and not self._in_range(value):
            return f'parameter {self.name} = {value!r}: must be {self.allowed()}'
        if self.choices and value not in self.choices:
            return f'parameter {self.name} = {value!r}: must be {self.allowed()}'
        return ''

    def _has_type(self, value: Any) -> bool:
        if self.type == BOOL:
            return isinstance(value, bool)
        if self.type == INTEGER:
            return isinstance(value, int) and not isinstance(value, bool)
        if self.type == DOUBLE:
            return isinstance(value, float)
        if self.type == STRING:
            return isinstance(value, str)
        return isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)

    def _in_range(self, value: float) -> bool:
        assert self.range is not None, 'only a spec with a range checks one'
        low, high = self.range
        if self.type == DOUBLE and any(math.isclose(value, edge, rel_tol=RELATIVE_TOLERANCE)
                                       for edge in (low, high)):
            return True
        return low <= value <= high

    def default_text(self) -> str:
        """The default as --help and the docs show it."""
        text = repr(self.default)
        return f'from {self.default_from}, else {text}' if self.default_from else text

    def ros_description(self) -> str:
        """The ParameterDescriptor's description: the text with the unit and default source."""
        text = self.description
        if self.unit:
            text = f'[{self.unit}] {text}'
        if self.default_from:
            text += f' (default from {self.default_from})'
        return text


@dataclasses.dataclass(frozen=True)
class ParameterTable:
    """The parameters of one node, in declaration order, and its retired names."""

    node: str
    package: str
    specs: tuple[ParameterSpec, ...]
    retired: tuple[RetiredName, ...] = ()

    def __post_init__(self) -> None:
        names = [spec.name for spec in self.specs]
        duplicate = {name for name in names if names.count(name) > 1}
        if duplicate:
            raise ValueError(f'{self.node}: parameters declared twice: {sorted(duplicate)}')
        for spec in self.specs:
            if spec.default_from and spec.default_from not in names:
                raise ValueError(f'{spec.name}: default_from {spec.default_from!r} is not a '
                                 f'parameter of {self.node}')
        for retired in self.retired:
            if retired.old in names or retired.new not in names:
                raise ValueError(f'{self.node}: retired {retired.old!r} -> {retired.new!r} '
                                 'must name an old name and a declared one')

    def __getitem__(self, name: str) -> ParameterSpec:
        for spec in self.specs:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        return any(spec.name == name for spec in self.specs)

    def __iter__(self):
        return iter(self.specs)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(spec.name for spec in self.specs)

    def defaults(self) -> dict[str, Any]:
        """Every parameter's static default (a dynamic one's value without its source)."""
        return {spec.name: spec.default for spec in self.specs}

    def retired_name(self, name: str) -> RetiredName | None:
        return next((r for r in self.retired if r.old == name), None)

    def problems(self, values: Mapping[str, Any]) -> list[str]:
        """The problems of the values of this table's parameters among `values`."""
        return [problem for name, value in values.items() if name in self
                for problem in [self[name].problem(value)] if problem]

    def check(self, values: Mapping[str, Any]) -> None:
        """ParameterError with every problem of `values` (see problems)."""
        problems = self.problems(values)
        if problems:
            raise ParameterError('; '.join(problems))

    def doc_rows(self) -> list[dict[str, str]]:
        """One row per parameter for the generated reference (all columns text)."""
        return [{'name': spec.name, 'type': spec.type, 'default': spec.default_text(),
                 'unit': spec.unit, 'range': spec.range_text(),
                 'read_only': 'yes' if spec.read_only else 'no',
                 'description': spec.description} for spec in self.specs]

    def help_text(self, summary: str, executable: str | None = None) -> str:
        """Usage, what the node does, and every parameter with type, default, unit and range."""
        executable = executable or self.node
        return help_text(executable, summary, self.specs, self.retired)


HELP_WIDTH = 100


def help_text(executable: str, summary: str, specs: Sequence[ParameterSpec] = (),
              retired: Iterable[RetiredName] = ()) -> str:
    """`<node> --help`: usage, the summary, each parameter as
    `name (default): type [unit], range, read-only` and its description below."""
    lines = [f'usage: {executable} [--help] [--ros-args [-p NAME:=VALUE] [--params-file FILE] '
             '[-r __node:=NAME] ...]', '', summary.strip(), '']
    if specs:
        lines.append('parameters (name (default): type [unit], allowed values; description):')
        for spec in specs:
            facts = [spec.type + (f' [{spec.unit}]' if spec.unit else '')]
            if spec.range_text():
                facts.append(('one of ' if spec.choices else '') + spec.range_text())
            if spec.read_only:
                facts.append('read-only')
            lines.append(f'  {spec.name} ({spec.default_text()}): {", ".join(facts)}')
            lines.extend(textwrap.wrap(spec.description, HELP_WIDTH, initial_indent=' ' * 6,
                                       subsequent_indent=' ' * 6))
        lines.append('')
    retired = list(retired)
    if retired:
        lines.append('renamed parameters (the old names are refused): ' + ', '.join(
            f'{r.old} -> {r.new}' for r in retired))
        lines.append('')
    lines.append('A parameter file needs a section for this node (or /**); an unknown '
                 'parameter name is refused.')
    return '\n'.join(lines) + '\n'


def markdown_table(table: ParameterTable) -> str:
    """The table's parameters as a Markdown table (the generated docs/parameters.md)."""
    columns = (('name', 'Name'), ('type', 'Type'), ('default', 'Default'), ('unit', 'Unit'),
               ('range', 'Range / choices'), ('read_only', 'Read-only'),
               ('description', 'Description'))
    lines = ['| ' + ' | '.join(title for _, title in columns) + ' |',
             '|' + '|'.join('---' for _ in columns) + '|']
    for spec, row in zip(table.specs, table.doc_rows(), strict=False):
        cells = {key: row[key].replace('|', '\\|') for key, _ in columns}
        cells['name'] = f'`{spec.name}`'
        cells['default'] = (f'from `{spec.default_from}`, else `{spec.default!r}`'
                            if spec.default_from else f'`{spec.default!r}`')
        lines.append('| ' + ' | '.join(cells[key] for key, _ in columns) + ' |')
    if table.retired:
        lines += ['', 'Renamed (the old name is refused with a hint): ' + ', '.join(
            f'`{r.old}` -> `{r.new}`' for r in table.retired) + '.']
    return '\n'.join(lines) + '\n'
