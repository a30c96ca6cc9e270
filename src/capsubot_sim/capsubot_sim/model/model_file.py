"""The model file: one YAML format for a robot's model parameters, read by every command and node.

    # capsubot model file, SI units
    model:
      M: 0.193                  # kg
      m: 0.074                  # kg
      c: 256.23                 # N/m
      F0: 1.25                  # N
      mu: 0.29
      g: 9.81                   # m/s^2
      nominal_voltage: 12.0     # V
      coil_time_constant: 0.0   # s
      force_exponent: 1.0
      force_gradient: 0.0       # 1/m
      stop_backward: 0.0        # m, 0: no stop
      stop_forward: 0.0         # m, 0: no stop
      restitution: 0.5
      air_gap: 0.0              # m, 0: the linear force law
      inductance_gap_share: 0.0
    identification: {...}       # optional: what `capsubot identify` found (ignored when read)

`model` maps ModelParams field names to numbers in SI units; a field left
out takes its default (Table 1, ideal solenoid, no stops), an unknown one is
an error. Each line that model_yaml writes says the field's meaning and its
allowed interval with the unit.
Besides `model`, only `identification` (a mapping, statistics of a fit) and
`description` (text) may appear at the top level. `capsubot --model FILE`
options and the nodes' `model_file` parameter read it with load_model_file.
"""
from __future__ import annotations

import math
import os
import pathlib
import tempfile
from collections.abc import Mapping
from typing import Any

from capsubot_sim.model.params import DESCRIPTIONS, FIELDS, RANGES, UNITS, ModelParams

ALLOWED_SECTIONS = ('model', 'identification', 'description')


class ModelFileError(ValueError):
    """A model file that cannot be read or does not describe a valid model; the message names the file and field."""


def parse_model_document(document: Any, source: str = 'model file') -> ModelParams:
    """ModelParams from a parsed model file (a mapping with a `model:` mapping); ModelFileError otherwise."""
    if not isinstance(document, Mapping):
        raise ModelFileError(f'{source}: expected a mapping with a "model:" section at the top level, '
                             f'got {type(document).__name__}')
    unknown = sorted(str(key) for key in document if key not in ALLOWED_SECTIONS)
    if unknown:
        raise ModelFileError(f'{source}: unknown top-level key(s) {unknown}; allowed: {list(ALLOWED_SECTIONS)}')
    if 'model' not in document:
        raise ModelFileError(f'{source}: no "model:" mapping (the parameters {", ".join(FIELDS)}, SI units)')
    model = document['model']
    if not isinstance(model, Mapping):
        raise ModelFileError(f'{source}: "model" must be a mapping of parameter names to numbers, '
                             f'got {type(model).__name__}')
    unknown = sorted(str(key) for key in model if key not in FIELDS)
    if unknown:
        raise ModelFileError(f'{source}: unknown model parameter(s) {unknown}; known: {list(FIELDS)}')
    values = {}
    for name, value in model.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            unit = UNITS[name] or 'dimensionless'
            raise ModelFileError(f'{source}: model.{name} must be a number ({unit}), got {value!r}')
        values[name] = float(value)
    try:
        return ModelParams(**values)
    except ValueError as error:
        raise ModelFileError(f'{source}: model.{error}') from None


def load_model_file(path: os.PathLike | str) -> ModelParams:
    """Read a model file; ModelFileError (naming the file and the field) when it is not a valid one."""
    import yaml

    path = pathlib.Path(os.path.expanduser(str(path)))
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ModelFileError(f'{path}: no such model file') from None
    except (OSError, UnicodeDecodeError) as error:
        raise ModelFileError(f'{path}: cannot read the model file: {error}') from None
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ModelFileError(f'{path}: not valid YAML: {error}') from None
    return parse_model_document(document, str(path))


def _number(value: float) -> str:
    """A float as YAML reads it back exactly (repr), never in a form YAML takes for a string."""
    text = repr(float(value))
    if 'e' in text and '.' not in text.split('e')[0]:
        mantissa, exponent = text.split('e')
        text = f'{mantissa}.0e{exponent}'
    return text


def model_yaml(params: ModelParams, *, description: str | None = None,
               identification: Mapping[str, Any] | None = None) -> str:
    """The text of a model file for params (every field, with its unit and meaning as a comment)."""
    import yaml

    lines = ['# capsubot model file: SI units (capsubot --model FILE, node parameter model_file)']
    if description:
        lines.append('description: ' + yaml.safe_dump(description, default_flow_style=True,
                                                      width=1000).strip().removesuffix('...').strip())
    lines.append('model:')
    width = max(len(name) for name in FIELDS)
    for name in FIELDS:
        value = getattr(params, name)
        if not math.isfinite(value):
            raise ValueError(f'{name} must be finite, got {value!r}')
        lines.append(f'  {name + ":":<{width + 1}} {_number(value):<22} # {DESCRIPTIONS[name]}; in {RANGES[name]}')
    text = '\n'.join(lines) + '\n'
    if identification:
        text += yaml.safe_dump({'identification': dict(identification)}, sort_keys=False,
                               default_flow_style=None, width=100)
    return text


def save_model_file(path: os.PathLike | str, params: ModelParams, *, description: str | None = None,
                    identification: Mapping[str, Any] | None = None) -> pathlib.Path:
    """Write a model file atomically (temporary file + rename); returns the path.

    identification: an optional mapping (e.g. the statistics of a fit),
    written as the `identification:` section; readers ignore it.
    """
    import yaml

    path = pathlib.Path(os.path.expanduser(str(path)))
    text = model_yaml(params, description=description, identification=identification)
    if parse_model_document(yaml.safe_load(text), str(path)) != params:
        raise RuntimeError('model file does not read back as written')  # a bug, never bad input
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix='.tmp')
    try:
        with os.fdopen(handle, 'w', encoding='utf-8') as stream:
            stream.write(text)
        os.replace(temporary, path)
    except BaseException:
        pathlib.Path(temporary).unlink(missing_ok=True)
        raise
    return path
