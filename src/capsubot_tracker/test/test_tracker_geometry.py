"""Rail axis, scale and the calibration geometry, against hand-computed values."""
from __future__ import annotations

import math

import numpy as np
import pytest

from capsubot_tracker.calibration_files import CameraCalibration, RailCalibration
from capsubot_tracker.geometry import (
    AxisFromMotion,
    MarkerScale,
    RailAxis,
    principal_direction,
    rail_calibration_geometry,
)


def test_positions_are_projections_on_the_axis():
    axis = RailAxis(np.array([10.0, 20.0]), np.array([0.6, 0.8]))
    points = np.array([[10.0, 20.0], [13.0, 24.0], [14.0, 17.0]])
    np.testing.assert_allclose(axis.along(points), [0.0, 5.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match='unit vector'):
        RailAxis(np.zeros(2), np.array([1.0, 1.0]))


def test_axis_endpoints_in_the_image():
    start, stop = RailAxis(np.array([100.0, 50.0]), np.array([1.0, 0.0])).endpoints(640, 240)
    np.testing.assert_allclose([start, stop], [[-0.5, 50.0], [639.5, 50.0]])
    assert RailAxis(np.array([100.0, 500.0]), np.array([1.0, 0.0])).endpoints(640, 240) is None


def test_rail_calibration_gives_origin_direction_and_scale():
    calibration = RailCalibration(640, 240, (100.0, 120.0), (500.0, 120.0), 0.080)
    axis, scale = rail_calibration_geometry(calibration)
    np.testing.assert_allclose(axis.origin, [100.0, 120.0])
    np.testing.assert_allclose(axis.direction, [1.0, 0.0])
    assert scale == pytest.approx(0.080 / 400.0)


def test_rail_calibration_points_are_undistorted():
    lens = CameraCalibration(640, 240, np.array([[500.0, 0, 320], [0, 500.0, 120], [0, 0, 1]]),
                             'plumb_bob', np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    calibration = RailCalibration(640, 240, (20.0, 120.0), (620.0, 120.0), 0.100)
    _, distorted_scale = rail_calibration_geometry(calibration)
    _, scale = rail_calibration_geometry(calibration, lens)
    ideal = lens.undistort_points(np.array([[20.0, 120.0], [620.0, 120.0]]))
    assert scale == pytest.approx(0.100 / (ideal[1, 0] - ideal[0, 0]))
    assert scale < distorted_scale  # barrel distortion squeezes the edges of the image


@pytest.mark.parametrize('angle', [0.0, 0.3, -1.2, math.pi / 2])
def test_principal_direction_points_right_or_down(angle):
    rng = np.random.default_rng(1)
    along = rng.uniform(-20, 20, 200)
    direction = np.array([math.cos(angle), math.sin(angle)])
    points = along[:, None] * direction + rng.normal(0, 0.05, (200, 1)) * np.array([-direction[1], direction[0]])
    found, extent, across = principal_direction(points - points.mean(axis=0))
    expected = direction if (direction[0] > 1e-9 or (abs(direction[0]) <= 1e-9 and direction[1] > 0)) else -direction
    np.testing.assert_allclose(found, expected, atol=1e-3)
    assert extent == pytest.approx(np.ptp(along), rel=0.01) and across == pytest.approx(0.05, rel=0.2)


def test_axis_from_motion_waits_for_travel_along_a_line():
    axis_finder = AxisFromMotion()
    assert axis_finder.add(np.array([100.0, 50.0]), None, 10.0) is None  # one point: nothing
    assert axis_finder.add(np.array([104.0, 53.0]), None, 10.0) is None  # 5 px of the 10 needed
    # The core oscillates along the same line while the housing stands: that gives the axis.
    for k in range(8):  # 2 + 8 centres: the 10 needed
        axis = axis_finder.add(np.array([104.0, 53.0]), np.array([200.0, 122.0]) + (k % 2) * np.array([8.0, 6.0]),
                               10.0)
    np.testing.assert_allclose(axis.direction, [0.8, 0.6], atol=1e-9)
    np.testing.assert_allclose(axis.origin, [100.0, 50.0])  # the first housing centre
    assert axis_finder.add(np.array([0.0, 0.0]), None, 10.0) is axis  # fixed from then on


def test_scatter_across_the_line_keeps_the_axis_unknown():
    axis_finder = AxisFromMotion(reversed=True)
    square = [(0, 0), (20, 0), (20, 20), (0, 20)]
    for point in square * 3:  # 20 px of extent, but not along a line
        assert axis_finder.add(np.array(point, dtype=float), None, 5.0) is None
    assert axis_finder.extent_px > 5.0 and axis_finder.across_px > 0.1 * axis_finder.extent_px
    line_only = AxisFromMotion(reversed=True)
    for x in range(0, 30, 3):
        axis = line_only.add(np.array([x, 0.0]), None, 5.0)
    np.testing.assert_allclose(axis.direction, [-1.0, 0.0])


def test_marker_scale_is_a_running_median():
    scale = MarkerScale(window=3)
    assert scale.value is None
    assert scale.add(0.02, 100.0) == pytest.approx(0.0002)
    scale.add(0.02, 50.0)
    assert scale.add(0.02, 100.0) == pytest.approx(0.0002)  # median of 0.0002, 0.0004, 0.0002
    scale.add(0.02, 50.0)
    assert scale.add(0.02, 50.0) == pytest.approx(0.0004)  # the first two have left the window
    with pytest.raises(ValueError, match='scale window'):
        MarkerScale(window=0)
