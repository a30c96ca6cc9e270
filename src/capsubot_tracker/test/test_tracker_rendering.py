"""The simulated camera against the geometry it is given: area sums and moments, blur,
occlusion, lighting, lens, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from capsubot_tracker.calibration_files import CameraCalibration
from capsubot_tracker.detection import MarkerDetector
from capsubot_tracker.outline import outline_from_edges, quadrilateral_centre
from capsubot_tracker.rendering import CameraView, LightingStep, MarkerRenderer, Occlusion, SimulatedCamera

VIEW = CameraView()


def relative_level(image):
    return image.astype(np.float64) - VIEW.background


@pytest.mark.parametrize('position', [0.0100, 0.01003, 0.010071, 0.0101])  # sub-pixel steps
def test_area_sum_and_first_moment_match_the_scene(position):
    """Exact area sampling keeps the scene's integral and first moment: their ratio is where
    the marker's pattern lies, to the rounding of 8-bit levels."""
    renderer = MarkerRenderer(view=CameraView(paper=VIEW.background + 100.0))  # only the ink shows
    level = relative_level(renderer.render(np.array([position]), None))
    ink = renderer.view.ink - renderer.view.background
    bits = level < ink / 2  # the black cells, 100 px marker of 6 cells
    columns = np.arange(VIEW.width)
    centre = renderer.view.image_point(position)
    expected_first = _ink_moment(renderer, centre, ink)
    assert level.sum() == pytest.approx(_ink_area(renderer, ink) + 100.0 * _paper_area(renderer), rel=2e-3)
    assert (level * columns).sum() / level.sum() == pytest.approx(expected_first, abs=0.02)  # 8-bit levels
    assert bits.any()


def _cells(renderer):
    values = renderer._cells['housing'] + renderer.view.background  # levels of the 8 x 8 cells
    return values, 20.0 / 6 / 1000 / renderer.view.metres_per_pixel


def _ink_area(renderer, ink):
    values, cell = _cells(renderer)
    return float(np.sum(values - renderer.view.background - 100.0) * cell * cell)


def _paper_area(renderer):
    values, cell = _cells(renderer)
    return values.size * cell * cell


def _ink_moment(renderer, centre, ink):
    values, cell = _cells(renderer)
    relative = values - renderer.view.background
    columns = centre[0] + (np.arange(values.shape[1]) - (values.shape[1] - 1) / 2) * cell
    weights = relative.sum(axis=0) * cell * cell
    return float((weights * columns).sum() / weights.sum())


def test_motion_blur_is_the_mean_of_the_positions_passed():
    renderer = MarkerRenderer()
    path = np.linspace(0.010, 0.0112, 16)
    blurred = renderer.render(path, None).astype(np.float64)
    mean = np.mean([renderer.render(np.array([p]), None).astype(np.float64) for p in path], axis=0)
    assert np.max(np.abs(blurred - mean)) <= 1.0  # both rounded to 8 bits


def test_noise_lighting_and_seeds():
    renderer = MarkerRenderer()
    still = lambda t: (np.full_like(t, 0.01), np.full_like(t, 0.05))  # noqa: E731
    camera = SimulatedCamera(renderer, still, fps=100.0, exposure=0.002, noise=3.0, seed=5,
                             lighting=(LightingStep(0.05, 0.5),))
    first, again = camera.frame(2), camera.frame(2)
    np.testing.assert_array_equal(first.image, again.image)
    clean = renderer.render(np.array([0.01]), np.array([0.05])).astype(np.float64)
    difference = first.image.astype(np.float64) - clean
    assert difference.std() == pytest.approx(3.0, rel=0.05) and abs(difference.mean()) < 0.1
    assert not np.array_equal(camera.frame(3).image, first.image)
    dimmed = camera.frame(6).image.astype(np.float64)  # 0.06 s: after the lighting step
    assert np.median(dimmed) == pytest.approx(0.5 * VIEW.background, abs=2)
    assert (camera.frame(2).stamp_ns, camera.frame(6).stamp_ns) == (20_000_000, 60_000_000)


def test_an_occluded_marker_is_covered_and_reported_hidden():
    renderer = MarkerRenderer()
    still = lambda t: (np.full_like(t, 0.01), np.full_like(t, 0.05))  # noqa: E731
    camera = SimulatedCamera(renderer, still, fps=100.0, exposure=0.0,
                             occlusions=(Occlusion('core', 0.1, 0.2),))
    before, during, after = camera.frame(9), camera.frame(10), camera.frame(20)
    assert before.core_visible and not during.core_visible and after.core_visible and during.housing_visible
    x0, y0 = np.floor(renderer.paper_corners('core', 0.05).min(axis=0)).astype(int)
    x1, y1 = np.ceil(renderer.paper_corners('core', 0.05).max(axis=0)).astype(int)
    patch = during.image[y0:y1, x0:x1]
    assert np.ptp(patch) == 0  # one grey card, no pattern left
    np.testing.assert_array_equal(during.image[:, :x0 - 40], before.image[:, :x0 - 40])  # housing as it was


def test_a_marker_leaving_the_frame_is_reported_hidden():
    renderer = MarkerRenderer()
    leaving = lambda t: (np.full_like(t, 0.0), 0.09 + 10.0 * t)  # noqa: E731
    camera = SimulatedCamera(renderer, leaving, fps=1000.0, exposure=0.0)
    # The core's paper reaches the right edge (639 px) when its centre is 66.7 px from it.
    edge_time = ((VIEW.width - 1 - 200.0 / 3 - 100.0) * VIEW.metres_per_pixel - 0.09) / 10.0
    index = math.floor(edge_time * 1000.0)
    assert camera.frame(index).core_visible and not camera.frame(index + 1).core_visible


def test_a_tilted_rail_puts_the_markers_where_marker_corners_says():
    view = CameraView(width=800, height=300, rail_origin=(100.0, 100.0), rail_angle=math.radians(10.0))
    renderer = MarkerRenderer(view=view)
    detection = MarkerDetector().detect(renderer.render(np.array([0.005]), np.array([0.045])))
    for observation, name, position in ((detection.housing, 'housing', 0.005), (detection.core, 'core', 0.045)):
        truth = renderer.marker_corners(name, position)
        assert np.max(np.abs(observation.centre - quadrilateral_centre(truth))) < 0.05


def test_a_lens_distorts_where_its_calibration_undoes_it():
    lens = CameraCalibration(640, 240, np.array([[600.0, 0, 320], [0, 600.0, 120], [0, 0, 1]]),
                             'plumb_bob', np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    renderer = MarkerRenderer(lens=lens)
    ideal = np.array([[20.0, 30.0], [320.0, 120.0], [600.0, 200.0]])
    raw = renderer.to_raw(ideal)
    assert np.max(np.abs(raw - ideal)) > 5.0  # barrel distortion moves the edges inwards
    np.testing.assert_allclose(lens.undistort_points(raw), ideal, atol=1e-6)
    core = MarkerDetector().detect(renderer.render(np.array([0.005]), np.array([0.060]))).core
    # The edges are curved in the raw frame: undistort the points on them, then fit the lines.
    edges = lens.undistort_points(core.edge_points.reshape(-1, 2)).reshape(core.edge_points.shape)
    outline = outline_from_edges(edges, lens.undistort_points(core.corners))
    assert np.max(np.abs(quadrilateral_centre(outline) - renderer.view.image_point(0.060))) < 0.05


def test_bad_camera_settings_are_refused():
    renderer = MarkerRenderer()
    still = lambda t: (t, t)  # noqa: E731
    with pytest.raises(ValueError, match=r'exposure must be in \[0, 1/fps'):
        SimulatedCamera(renderer, still, fps=240.0, exposure=0.005)
    with pytest.raises(ValueError, match='occlusion marker must be one of housing, core'):
        Occlusion('coil', 0.0, 1.0)
    with pytest.raises(ValueError, match='metres_per_pixel'):
        CameraView(metres_per_pixel=0.0)
