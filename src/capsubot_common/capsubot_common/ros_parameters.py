"""rclpy side of the parameter tables (capsubot_common.parameters): declarations with
ParameterDescriptors, the start-up checks and run-time validation.

`declare_parameters(node, table, argv=...)` is what every node calls first:

1. the parameters the command line gives the node (node_args.given_parameters: its
   `--params-file` sections and `-p` overrides, plus the program's own overrides) are
   checked before anything is declared: a retired name is refused with its new name, a
   value the table refuses with the parameter, what it allows and where the value came from;
2. each parameter is declared with a descriptor: the description with the unit, the range
   as floating_point_range/integer_range (rclpy enforces it, also at run time), read_only,
   the choices in additional_constraints (enforced by `on_parameter_change`); a dynamic
   default (`default_from`) comes from `dynamic_defaults(values)`, checked as a given value;
3. a given name the node did not declare is refused, with close matches.

Any refusal is a ParameterError; run_node reports it in one line and exits with
PARAMETER_ERROR_EXIT.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.parameter import Parameter

from . import node_args
from .parameters import DOUBLE, INTEGER, STRING_ARRAY, ParameterError, ParameterSpec, ParameterTable


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ParameterDescriptor of `spec` (see the module docstring)."""
    result = ParameterDescriptor(name=spec.name, description=spec.ros_description(),
                                 read_only=spec.read_only)
    if spec.choices:
        result.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.range is not None and spec.type == DOUBLE:
        result.floating_point_range = [FloatingPointRange(
            from_value=float(spec.range[0]), to_value=float(spec.range[1]), step=0.0)]
    elif spec.range is not None and spec.type == INTEGER:
        result.integer_range = [IntegerRange(
            from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)]
    return result


def declare_parameters(node, table: ParameterTable, *, argv: Sequence[str],
                       overrides: Iterable[Parameter] = (),
                       dynamic_defaults: Callable[[dict], Mapping[str, Any]] | None = None
                       ) -> dict[str, Any]:
    """Check what the node is given, declare every parameter of `table`, refuse unknown
    names (module docstring); the values the node starts with, by name."""
    fqn = node.get_fully_qualified_name()
    given = node_args.given_parameters(argv, fqn)
    given.update({p.name: node_args.GivenParameter(p.name, p.value, 'the program')
                  for p in overrides})
    node_args.check_given_values(table, given)
    values: dict[str, Any] = {}
    for spec in table:
        if not spec.default_from:
            values[spec.name] = _declare(node, spec, spec.default)
    dynamic = [spec for spec in table if spec.default_from]
    if dynamic:
        defaults = dict(dynamic_defaults(values)) if dynamic_defaults else {}
        for spec in dynamic:
            default = defaults.get(spec.name, spec.default)
            problem = spec.problem(default)
            if problem:
                raise ParameterError(f'{problem} (from {spec.default_from} '
                                     f'{values[spec.default_from]!r})')
            values[spec.name] = _declare(node, spec, default)
    node_args.check_unknown_names(fqn, given, node.list_parameters([], 0).names)
    return values


def _declare(node, spec: ParameterSpec, default: Any) -> Any:
    """Declare one parameter; its value (the default, or what the node was given)."""
    initial = Parameter.Type.STRING_ARRAY if spec.type == STRING_ARRAY and not default else default
    try:
        node.declare_parameter(spec.name, initial, descriptor(spec))
    except ParameterException as error:  # what the checks before did not foresee
        raise ParameterError(f'parameter {spec.name}: {error}; it must be {spec.allowed()}') \
            from None
    try:
        return node.get_parameter(spec.name).value
    except ParameterUninitializedException:  # a list declared by type and given no value
        return list(default)


def on_parameter_change(node, table: ParameterTable,
                        apply: Callable[[list[Parameter]], SetParametersResult]) -> None:
    """Run-time changes: refuse a value the table refuses (its choices; rclpy has checked
    type, range and read-only before), else hand the change to `apply`."""
    def validate(parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in table:
                problem = table[parameter.name].problem(parameter.value)
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
        return apply(parameters)
    node.add_on_set_parameters_callback(validate)


def read_at_start(table: ParameterTable, what: str, also: Iterable[str] = ()
                  ) -> Callable[[list[Parameter]], SetParametersResult]:
    """An `apply` for nodes that read their parameters once: a change of one of them (or of
    the names in `also`) is refused, saying `what` to do instead."""
    fixed = set(table.names) | set(also)

    def refuse(parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in fixed:
                return SetParametersResult(successful=False,
                                           reason=f'{parameter.name} is read at start; {what}')
        return SetParametersResult(successful=True)
    return refuse
