"""The tracker's two calibration files: the rail (scale and axis) and the camera (lens).

rail_calibration YAML (written by hand from one frame of the camera):

    image_width: 640          # px, of the frames the points were read in
    image_height: 240
    point_a: [102.5, 120.0]   # px (x right, y down): rail position 0
    point_b: [602.5, 121.0]   # px: a point further along the rail, positions grow towards it
    distance: 0.100           # m along the rail from point_a to point_b

camera calibration YAML: the `camera_info` format that ROS camera drivers
and `camera_calibration` write (camera_calibration_parsers): image_width,
image_height, camera_name, camera_matrix, distortion_model,
distortion_coefficients, rectification_matrix, projection_matrix; matrices
as {rows, cols, data}. Distortion models plumb_bob (5 coefficients),
rational_polynomial (8) and equidistant (4, fisheye).

Every problem is a `CalibrationFileError` naming the file and the field;
unknown fields are refused (a misspelt one would otherwise be ignored).
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any

import cv2
import numpy as np
import yaml

#: Coefficient count of each supported distortion model (ROS sensor_msgs/distortion_models).
DISTORTION_MODELS = {'plumb_bob': 5, 'rational_polynomial': 8, 'equidistant': 4}
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_RAIL_FIELDS = ('image_width', 'image_height', 'point_a', 'point_b', 'distance')
_CAMERA_REQUIRED = ('image_width', 'image_height', 'camera_matrix', 'distortion_model',
                    'distortion_coefficients')
_CAMERA_OPTIONAL = ('camera_name', 'rectification_matrix', 'projection_matrix')


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and the field."""


@dataclasses.dataclass(frozen=True)
class RailCalibration:
    """Two image points on the rail and the distance between them (px, px, m)."""

    image_width: int
    image_height: int
    point_a: tuple[float, float]
    point_b: tuple[float, float]
    distance: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.distance) and self.distance > 0.0):
            raise ValueError(f'distance must be a finite number > 0 m, got {self.distance!r}')
        if math.dist(self.point_a, self.point_b) < 10.0:
            raise ValueError(f'point_a {self.point_a} and point_b {self.point_b} must be at least '
                             '10 px apart (farther apart gives a better scale)')


@dataclasses.dataclass(frozen=True, eq=False)
class CameraCalibration:
    """A camera's intrinsics and lens distortion (camera_info)."""

    image_width: int
    image_height: int
    camera_matrix: np.ndarray
    distortion_model: str
    distortion_coefficients: np.ndarray

    def __post_init__(self) -> None:
        expected = DISTORTION_MODELS.get(self.distortion_model)
        if expected is None:
            raise ValueError(f'distortion_model {self.distortion_model!r} is not supported; '
                             f'supported: {", ".join(DISTORTION_MODELS)}')
        if self.distortion_coefficients.shape != (expected,):
            raise ValueError(f'distortion_model {self.distortion_model} needs {expected} '
                             f'distortion_coefficients, got {self.distortion_coefficients.size}')
        matrix = self.camera_matrix
        if matrix.shape != (3, 3) or not (matrix[0, 0] > 0 and matrix[1, 1] > 0 and matrix[2, 2] == 1.0):
            raise ValueError('camera_matrix must be 3x3 [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0')

    def undistort_points(self, points: np.ndarray) -> np.ndarray:
        """Pixel points (N, 2) of the raw image to the same camera without distortion (px)."""
        source = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2)
        if self.distortion_model == 'equidistant':
            ideal = cv2.fisheye.undistortPoints(source, self.camera_matrix, self.distortion_coefficients,
                                                P=self.camera_matrix, criteria=_UNDISTORT_CRITERIA)
        else:
            ideal = cv2.undistortPoints(source, self.camera_matrix, self.distortion_coefficients,
                                        P=self.camera_matrix, criteria=_UNDISTORT_CRITERIA)
        return ideal.reshape(-1, 2)


def _load_mapping(path: pathlib.Path | str, what: str) -> tuple[pathlib.Path, dict[str, Any]]:
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise CalibrationFileError(f'{what} {path}: cannot read it ({error.strerror})') from error
    except yaml.YAMLError as error:
        raise CalibrationFileError(f'{what} {path}: not valid YAML ({error})') from error
    if not isinstance(data, dict):
        raise CalibrationFileError(f'{what} {path}: expected a mapping of fields, got {type(data).__name__}')
    return path, data


def _check_fields(path, what, data, required, optional=()):
    missing = [name for name in required if name not in data]
    if missing:
        raise CalibrationFileError(f'{what} {path}: missing field {", ".join(missing)} '
                                   f'(needs {", ".join(required)})')
    unknown = sorted(set(data) - set(required) - set(optional))
    if unknown:
        raise CalibrationFileError(f'{what} {path}: unknown field {", ".join(unknown)} '
                                   f'(known: {", ".join((*required, *optional))})')


def _size(path, what, data, name) -> int:
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 100_000:
        raise CalibrationFileError(f'{what} {path}: {name} must be an integer in [1, 100000] px, got {value!r}')
    return value


def _numbers(path, what, name, value, count=None) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise CalibrationFileError(f'{what} {path}: {name} must be a list of numbers, got {value!r}')
    array = np.asarray(value, dtype=np.float64)
    if count is not None and array.size != count:
        raise CalibrationFileError(f'{what} {path}: {name} must have {count} numbers, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise CalibrationFileError(f'{what} {path}: {name} must be finite, got {value!r}')
    return array


def load_rail_calibration(path: pathlib.Path | str) -> RailCalibration:
    """Read a rail_calibration YAML file (module docstring)."""
    what = 'rail calibration'
    path, data = _load_mapping(path, what)
    _check_fields(path, what, data, _RAIL_FIELDS)
    width, height = _size(path, what, data, 'image_width'), _size(path, what, data, 'image_height')
    points = {}
    for name in ('point_a', 'point_b'):
        x, y = _numbers(path, what, name, data[name], count=2)
        if not (-0.5 <= x <= width - 0.5 and -0.5 <= y <= height - 0.5):
            raise CalibrationFileError(f'{what} {path}: {name} ({x}, {y}) px lies outside the '
                                       f'{width}x{height} image')
        points[name] = (float(x), float(y))
    distance = data['distance']
    if isinstance(distance, bool) or not isinstance(distance, (int, float)):
        raise CalibrationFileError(f'{what} {path}: distance must be a number (m), got {distance!r}')
    try:
        return RailCalibration(width, height, points['point_a'], points['point_b'], float(distance))
    except ValueError as error:
        raise CalibrationFileError(f'{what} {path}: {error}') from error


def _matrix(path, what, data, name, rows, cols) -> np.ndarray:
    value = data[name]
    if not isinstance(value, dict) or 'data' not in value:
        raise CalibrationFileError(f'{what} {path}: {name} must be a mapping with rows, cols and data')
    if value.get('rows', rows) != rows or value.get('cols', cols) != cols:
        raise CalibrationFileError(f'{what} {path}: {name} must be {rows}x{cols}, '
                                   f'got {value.get("rows")}x{value.get("cols")}')
    return _numbers(path, what, f'{name}.data', value['data'], count=rows * cols).reshape(rows, cols)


def load_camera_calibration(path: pathlib.Path | str) -> CameraCalibration:
    """Read a camera_info YAML file (module docstring)."""
    what = 'camera calibration'
    path, data = _load_mapping(path, what)
    _check_fields(path, what, data, _CAMERA_REQUIRED, _CAMERA_OPTIONAL)
    width, height = _size(path, what, data, 'image_width'), _size(path, what, data, 'image_height')
    camera_matrix = _matrix(path, what, data, 'camera_matrix', 3, 3)
    model = data['distortion_model']
    if model not in DISTORTION_MODELS:
        raise CalibrationFileError(f'{what} {path}: distortion_model {model!r} is not supported; '
                                   f'supported: {", ".join(DISTORTION_MODELS)}')
    coefficients = data['distortion_coefficients']
    count = DISTORTION_MODELS[model]
    rows_cols = (1, coefficients.get('cols', count)) if isinstance(coefficients, dict) else (1, count)
    distortion = _matrix(path, what, data, 'distortion_coefficients', *rows_cols).ravel()
    for name, shape in (('rectification_matrix', (3, 3)), ('projection_matrix', (3, 4))):
        if name in data:
            _matrix(path, what, data, name, *shape)
    try:
        return CameraCalibration(width, height, camera_matrix, model, distortion)
    except ValueError as error:
        raise CalibrationFileError(f'{what} {path}: {error}') from error


def camera_info_calibration(width: int, height: int, k, d, distortion_model: str) -> CameraCalibration | None:
    """The lens of a sensor_msgs/CameraInfo's fields (k: the 3x3 camera matrix row by row, d:
    the distortion coefficients); None for a camera without calibration (k all zeros, as
    drivers publish it then) or without distortion (no coefficients, or all zero).
    ValueError for an unsupported model or a coefficient count that does not fit it."""
    matrix = np.asarray(k, dtype=np.float64).reshape(3, 3)
    coefficients = np.asarray(d, dtype=np.float64).ravel()
    if not matrix.any() or not coefficients.any():
        return None
    try:
        return CameraCalibration(int(width), int(height), matrix, distortion_model, coefficients)
    except ValueError as error:
        raise ValueError(f'camera_info: {error}') from error
