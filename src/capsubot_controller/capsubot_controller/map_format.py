"""The velocity map file, its header and arrays, and the checks a file must pass (no rclpy).

File format (`FORMAT_NAME`, version `FORMAT_VERSION`): one zip archive, the
layout of numpy's .npz, with a UTF-8 JSON member `header.json` (format name
and version, grid, source, model parameters (null for a measured map),
amplitude, nominal voltage, code version, creation time, units) and one .npy
member per per-point array. Why: a single self-describing file, arrays
stored exactly (float64, no text round trip) and compressed, no pickle
anywhere (loading cannot execute code), and readable without this package:
`numpy.load(path)['velocity']`, and the header with any zip tool (`unzip -p
map.npz header.json`). Version 1 files (ideal model only) are still read.
"""
from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping

import numpy as np

from capsubot_controller.map_grid import MapGrid

FORMAT_NAME = 'capsubot.velocity_map'
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
HEADER_MEMBER = 'header.json'
#: Map sources (VelocityMap.source['kind']).
SOURCE_MODEL, SOURCE_MEASURED = 'model', 'measured'
#: Unit of the cost array of each source.
COST_UNIT = {SOURCE_MODEL: 'J/m', SOURCE_MEASURED: 's/m (on-time per metre)'}
#: Per-point arrays stored in the file: name -> (numpy dtype kind, unit of a model map).
ARRAYS: Mapping[str, tuple[str, str]] = {
    'period_steps': ('i', 'steps'),
    'on_steps': ('i', 'steps'),
    'period': ('f', 's'),
    'duty': ('f', '1'),
    'velocity': ('f', 'm/s'),
    'converged': ('b', 'bool'),
    'periods_to_converge': ('i', 'periods'),
    'residual': ('f', 'model units'),
    'energy_per_metre': ('f', 'J/m'),
}


class MapFileError(ValueError):
    """A map file that is malformed, of another format version, or built for other parameters."""


def check_arrays(grid: MapGrid, arrays: Mapping[str, np.ndarray]) -> None:
    """Every array present, 1-D, of the grid's length and kind, and the grid columns exact."""
    missing = [name for name in ARRAYS if name not in arrays]
    if missing:
        raise MapFileError(f'map arrays missing: {", ".join(missing)}')
    for name, (kind, _) in ARRAYS.items():
        array = arrays[name]
        if not isinstance(array, np.ndarray) or array.shape != (grid.size,):
            shape = getattr(array, 'shape', None)
            raise MapFileError(f'map array {name!r} has shape {shape}, '
                               f'the grid needs ({grid.size},)')
        if array.dtype.kind != kind:
            raise MapFileError(f'map array {name!r} has dtype {array.dtype}, '
                               f'expected kind {kind!r}')
    period_steps, on_steps = grid.points()
    if not (np.array_equal(arrays['period_steps'], period_steps)
            and np.array_equal(arrays['on_steps'], on_steps)):
        raise MapFileError('map points (period_steps, on_steps) do not match the grid')
    if not np.allclose(arrays['period'], period_steps * grid.step, rtol=1e-12, atol=0):
        raise MapFileError('map array period does not equal period_steps * step')
    if not np.allclose(arrays['duty'], on_steps / period_steps, rtol=1e-12, atol=0):
        raise MapFileError('map array duty does not equal on_steps / period_steps')
    converged = arrays['converged']
    if not np.all(np.isfinite(arrays['velocity'][converged])):
        raise MapFileError('map array velocity is not finite at a converged point')


def read_header(archive: zipfile.ZipFile, path) -> dict:
    try:
        header = json.loads(archive.read(HEADER_MEMBER).decode('utf-8'))
    except KeyError:
        raise MapFileError(f'{path}: not a velocity map ({HEADER_MEMBER} missing)') from None
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise MapFileError(f'{path}: {HEADER_MEMBER} is not valid JSON: {error}') from None
    if not isinstance(header, dict):
        raise MapFileError(f'{path}: {HEADER_MEMBER} is not a JSON object')
    if header.get('format') != FORMAT_NAME:
        raise MapFileError(f'{path}: format is {header.get("format")!r}, expected {FORMAT_NAME!r}')
    version = header.get('format_version')
    if version not in READABLE_VERSIONS:
        raise MapFileError(f'{path}: format version {version!r}; this code reads versions '
                           f'{", ".join(map(str, READABLE_VERSIONS))} (rebuild with `capsubot map build`)')
    required: list[tuple[str, type | tuple[type, ...]]] = [
        ('grid', dict), ('amplitude', (int, float)), ('code_version', str), ('created', str)]
    if version == 1:
        required += [('model_params', dict), ('nominal_voltage', (int, float))]
    else:
        required += [('source', dict)]
    for key, kind in required:
        if not isinstance(header.get(key), kind) or isinstance(header.get(key), bool):
            raise MapFileError(f'{path}: header field {key!r} missing or of the wrong type')
    if version == 2 and not (header.get('model_params') is None or isinstance(header['model_params'], dict)):
        raise MapFileError(f'{path}: header field \'model_params\' must be an object or null')
    return header


def header_params(header: dict, path):
    """ModelParams of a model map's header (None for a measured map); MapFileError when invalid."""
    from capsubot_sim.model import ModelParams
    from capsubot_sim.model.params import FIELDS, TABLE1_FIELDS

    if header['format_version'] == 1:  # the ideal model; the nominal voltage stood beside it
        expected, values = set(TABLE1_FIELDS), dict(header['model_params'])
        if set(values) == expected:
            values['nominal_voltage'] = header['nominal_voltage']
    else:
        if header['model_params'] is None:
            if header['source'].get('kind') != SOURCE_MEASURED:
                raise MapFileError(f'{path}: model_params missing from a map of kind '
                                   f'{header["source"].get("kind")!r}')
            return None
        expected, values = set(FIELDS), dict(header['model_params'])
    if set(header['model_params']) != expected:
        raise MapFileError(f'{path}: model_params must have exactly the fields '
                           f'{sorted(expected)}, got {sorted(header["model_params"])}')
    try:
        return ModelParams.from_dict(values)
    except (TypeError, ValueError, KeyError) as error:
        raise MapFileError(f'{path}: model_params invalid: {error}') from None
