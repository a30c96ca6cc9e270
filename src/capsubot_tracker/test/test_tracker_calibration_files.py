"""Rail and camera calibration files: good ones read, bad ones refused naming the field."""
from __future__ import annotations

import textwrap

import cv2
import numpy as np
import pytest

from capsubot_tracker.calibration_files import CalibrationFileError, load_camera_calibration, load_rail_calibration

RAIL = """\
image_width: 640
image_height: 240
point_a: [102.5, 120.0]
point_b: [602.5, 121.0]
distance: 0.100
"""

# As camera_calibration / camera_info_manager write it.
CAMERA = """\
image_width: 640
image_height: 480
camera_name: rail_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [612.5, 0.0, 318.2, 0.0, 611.9, 241.7, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.21, 0.05, 0.0011, -0.0007, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [590.1, 0.0, 317.5, 0.0, 0.0, 601.3, 242.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def write(tmp_path, text, name='calibration.yaml'):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_rail_calibration_is_read(tmp_path):
    calibration = load_rail_calibration(write(tmp_path, RAIL))
    assert (calibration.image_width, calibration.image_height) == (640, 240)
    assert calibration.point_a == (102.5, 120.0) and calibration.point_b == (602.5, 121.0)
    assert calibration.distance == 0.1


@pytest.mark.parametrize('edit, message', [
    (lambda t: t.replace('distance: 0.100\n', ''), 'missing field distance'),
    (lambda t: t.replace('point_a: [102.5, 120.0]\n', ''), 'missing field point_a'),
    (lambda t: t + 'distnace: 0.1\n', 'unknown field distnace'),
    (lambda t: t.replace('0.100', '-0.1'), 'distance must be a finite number > 0 m'),
    (lambda t: t.replace('0.100', 'ten'), r'distance must be a number \(m\)'),
    (lambda t: t.replace('[602.5, 121.0]', '[700.0, 121.0]'), 'point_b .* lies outside the 640x240 image'),
    (lambda t: t.replace('[602.5, 121.0]', '[105.0, 120.0]'), 'point_a .* and point_b .* must be at least 10 px apart'),
    (lambda t: t.replace('[602.5, 121.0]', '[602.5]'), 'point_b must have 2 numbers'),
    (lambda t: t.replace('image_width: 640', 'image_width: 640.5'), 'image_width must be an integer'),
    (lambda t: '- just a list\n', 'expected a mapping of fields'),
    (lambda t: 'point_a: [1, 2\n', 'not valid YAML'),
])
def test_a_bad_rail_calibration_names_the_field(tmp_path, edit, message):
    path = write(tmp_path, edit(RAIL))
    with pytest.raises(CalibrationFileError, match=f'rail calibration {path}: {message}'):
        load_rail_calibration(path)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(CalibrationFileError, match='cannot read it'):
        load_rail_calibration(tmp_path / 'nowhere.yaml')


def test_a_camera_info_file_is_read_and_undistorts_points(tmp_path):
    camera = load_camera_calibration(write(tmp_path, CAMERA))
    assert (camera.image_width, camera.image_height, camera.distortion_model) == (640, 480, 'plumb_bob')
    np.testing.assert_allclose(camera.camera_matrix[0], [612.5, 0.0, 318.2])
    # Undistortion inverts OpenCV's own projection with the same model.
    ideal = np.array([[10.0, 20.0], [320.0, 240.0], [630.0, 470.0]])
    normalised = (ideal - camera.camera_matrix[:2, 2]) / np.diag(camera.camera_matrix)[:2]
    raw, _ = cv2.projectPoints(np.column_stack([normalised, np.ones(3)]), np.zeros(3), np.zeros(3),
                               camera.camera_matrix, camera.distortion_coefficients)
    np.testing.assert_allclose(camera.undistort_points(raw.reshape(-1, 2)), ideal, atol=1e-6)


def test_equidistant_and_rational_models(tmp_path):
    fisheye = CAMERA.replace('plumb_bob', 'equidistant').replace(
        'cols: 5\n  data: [-0.21, 0.05, 0.0011, -0.0007, 0.0]', 'cols: 4\n  data: [0.05, -0.01, 0.002, 0.0]')
    camera = load_camera_calibration(write(tmp_path, fisheye))
    ideal = np.array([[100.0, 100.0], [500.0, 400.0]])
    normalised = (ideal - camera.camera_matrix[:2, 2]) / np.diag(camera.camera_matrix)[:2]
    raw, _ = cv2.fisheye.projectPoints(np.column_stack([normalised, np.ones(2)]).reshape(-1, 1, 3),
                                       np.zeros(3), np.zeros(3), camera.camera_matrix,
                                       camera.distortion_coefficients)
    np.testing.assert_allclose(camera.undistort_points(raw.reshape(-1, 2)), ideal, atol=1e-4)
    rational = CAMERA.replace('plumb_bob', 'rational_polynomial').replace(
        'cols: 5\n  data: [-0.21, 0.05, 0.0011, -0.0007, 0.0]', 'cols: 8\n  data: [-0.2, 0.05, 0, 0, 0, 0.01, 0, 0]')
    assert load_camera_calibration(write(tmp_path, rational, 'r.yaml')).distortion_coefficients.size == 8


@pytest.mark.parametrize('edit, message', [
    (lambda t: t.replace('distortion_model: plumb_bob\n', ''), 'missing field distortion_model'),
    (lambda t: t[:t.index('camera_matrix:')] + t[t.index('distortion_model:'):], 'missing field camera_matrix'),
    (lambda t: t.replace('image_height: 480\n', ''), 'missing field image_height'),
    (lambda t: t.replace('plumb_bob', 'kannala_brandt'),
     "distortion_model 'kannala_brandt' is not supported; supported: plumb_bob, rational_polynomial, equidistant"),
    (lambda t: t.replace('cols: 5\n  data: [-0.21, 0.05, 0.0011, -0.0007, 0.0]',
                         'cols: 4\n  data: [-0.21, 0.05, 0, 0]'),
     'distortion_model plumb_bob needs 5 distortion_coefficients, got 4'),
    (lambda t: t.replace('data: [612.5, 0.0, 318.2,', 'data: [612.5, 0.0,'), 'camera_matrix.data must have 9 numbers'),
    (lambda t: t.replace('612.5', '-612.5'), 'camera_matrix must be 3x3 .* fx, fy > 0'),
    (lambda t: t + 'binning_x: 2\n', 'unknown field binning_x'),
    (lambda t: t.replace('rows: 3\n  cols: 4', 'rows: 3\n  cols: 3'), 'projection_matrix must be 3x4'),
])
def test_a_bad_camera_calibration_names_the_field(tmp_path, edit, message):
    path = write(tmp_path, edit(CAMERA))
    with pytest.raises(CalibrationFileError, match=f'camera calibration {path}: {message}'):
        load_camera_calibration(path)
