"""Marker detection on rendered frames: corners, sides, one marker, wrong dictionary, ids."""
from __future__ import annotations

import numpy as np
import pytest

from capsubot_tracker.detection import (
    MarkerDetector,
    MarkerLayout,
    dictionary_names,
    find_dictionaries,
    predefined_dictionary,
    threshold_window,
)
from capsubot_tracker.outline import quadrilateral_centre, quadrilateral_side
from capsubot_tracker.rendering import CameraView, MarkerRenderer

HOUSING, CORE = 0.010, 0.050  # m along the rail


def frame(renderer=None, housing=HOUSING, core=CORE, **render):
    renderer = renderer or MarkerRenderer()
    return renderer.render(None if housing is None else np.array([housing]),
                           None if core is None else np.array([core]), **render)


@pytest.mark.parametrize('shift', [0.0, 0.23, 0.5, 0.77])  # px: sub-pixel placements
def test_both_markers_found_with_sub_pixel_centres_and_exact_sides(shift):
    renderer = MarkerRenderer()
    offset = shift * renderer.view.metres_per_pixel
    detection = MarkerDetector().detect(frame(renderer, HOUSING + offset, CORE + offset,
                                              noise=2.0, rng=np.random.default_rng(3)))
    for observation, name, position in ((detection.housing, 'housing', HOUSING), (detection.core, 'core', CORE)):
        truth = renderer.marker_corners(name, position + offset)
        assert np.max(np.abs(observation.centre - quadrilateral_centre(truth))) < 0.04  # px, noise 2 grey levels
        assert np.max(np.abs(observation.outline - truth)) < 0.05
        assert np.max(np.abs(observation.corners - truth)) < 0.3  # ArUco's L-corners: ~0.15 px in
        assert observation.side == pytest.approx(100.0, abs=0.03)  # 20 mm at 0.2 mm/px
    assert detection.problem(MarkerLayout()) is None
    assert detection.other_ids == () and detection.duplicate_ids == ()


def test_motion_blur_keeps_the_centre_at_mid_exposure_and_the_side():
    renderer = MarkerRenderer()
    path = CORE + np.linspace(-0.0006, 0.0006, 16)  # 1.2 mm = 6 px of blur
    image = renderer.render(np.array([HOUSING]), path)
    core = MarkerDetector().detect(image).core
    assert core.centre[0] == pytest.approx(quadrilateral_centre(renderer.marker_corners('core', CORE))[0], abs=0.05)
    assert core.side == pytest.approx(100.0, abs=0.05)


def test_window_search_finds_what_the_whole_frame_search_finds():
    renderer = MarkerRenderer()
    windowed, whole = MarkerDetector(), MarkerDetector(search_margin=0.0)
    for step in range(6):
        image = frame(renderer, HOUSING + 0.0004 * step, CORE - 0.0011 * step, noise=2.0,
                      rng=np.random.default_rng(step))
        a, b = windowed.detect(image), whole.detect(image)
        assert b.full_frame_search
        assert a.full_frame_search == (step == 0)
        for name in ('housing', 'core'):
            np.testing.assert_allclose(getattr(a, name).centre, getattr(b, name).centre, atol=0.02)


def test_a_marker_that_jumps_out_of_its_window_is_found_in_the_same_frame():
    renderer = MarkerRenderer()
    detector = MarkerDetector()
    detector.detect(frame(renderer))
    detector.detect(frame(renderer))
    jumped = detector.detect(frame(renderer, core=CORE + 0.030))  # 150 px in one frame
    assert jumped.full_frame_search
    assert jumped.core.centre[0] == pytest.approx(renderer.view.image_point(CORE + 0.030)[0], abs=0.05)


def test_one_marker_only_gives_the_other_as_not_found():
    detection = MarkerDetector().detect(frame(core=None))
    assert detection.housing is not None and detection.core is None
    assert detection.problem(MarkerLayout()) == 'core marker (id 1) of dictionary 4X4_50 not found'


def test_a_covered_marker_is_not_found_in_any_search():
    renderer = MarkerRenderer()
    detector = MarkerDetector()
    detector.detect(frame(renderer))
    for _ in range(10):  # window, whole frame fitted, and the periodic default search
        detection = detector.detect(frame(renderer, covered=('housing',)))
        assert detection.housing is None and detection.core is not None


def test_the_wrong_dictionary_finds_nothing_and_says_so():
    printed = MarkerRenderer(MarkerLayout(dictionary='5X5_100'))
    image = frame(printed, noise=1.0, rng=np.random.default_rng(0))
    detection = MarkerDetector().detect(image)  # looking for 4X4_50
    assert detection.housing is None and detection.core is None
    problem = detection.problem(MarkerLayout())
    assert problem.startswith('housing marker (id 0) and core marker (id 1) of dictionary 4X4_50 not found')
    assert 'square candidates decoded to no marker of 4X4_50: a wrong dictionary?)' in problem
    seen = find_dictionaries(image)
    assert seen['5X5_100'] == (0, 1) and '4X4_50' not in seen


def test_other_ids_and_duplicates_are_reported():
    other = MarkerRenderer(MarkerLayout(housing_id=7, core_id=1))
    detection = MarkerDetector().detect(frame(other))
    assert detection.housing is None and detection.other_ids == (7,)
    assert 'other ids of the dictionary seen: 7' in detection.problem(MarkerLayout())
    twin = MarkerRenderer(MarkerLayout(housing_id=1, core_id=2))  # id 1 printed twice
    first, second = frame(twin, housing=0.0, core=None), frame(twin, housing=0.060, core=None)
    image = np.where(second != twin.view.background, second, first)
    detection = MarkerDetector().detect(image)
    assert detection.core is None and detection.duplicate_ids == (1,)
    assert 'id 1 seen more than once' in detection.problem(MarkerLayout())


def test_configured_ids_and_sides_are_used():
    layout = MarkerLayout(dictionary='DICT_6X6_250', housing_id=17, core_id=42, housing_side=0.015,
                          core_side=0.010)
    renderer = MarkerRenderer(layout, CameraView(metres_per_pixel=0.0001))
    detection = MarkerDetector(layout).detect(frame(renderer, housing=0.002, core=0.030))
    assert detection.housing.marker_id == 17 and detection.core.marker_id == 42
    assert detection.housing.side == pytest.approx(150.0, abs=0.1)
    assert detection.core.side == pytest.approx(100.0, abs=0.1)


@pytest.mark.parametrize('fields, message', [
    ({'dictionary': '4x4_49'}, "unknown ArUco dictionary '4x4_49'; known: 4X4_100"),
    ({'housing_id': 50}, r'housing_id must be an integer in \[0, 49\]'),
    ({'core_id': 0}, 'housing_id and core_id must differ'),
    ({'core_side': 0.0}, r'core_side must be in \[0.001, 1\] m'),
])
def test_a_bad_layout_is_refused_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        MarkerLayout(**fields)


def test_dictionary_names_and_threshold_windows():
    assert '4X4_50' in dictionary_names() and 'APRILTAG_36H11' in dictionary_names()
    assert predefined_dictionary('dict_4x4_50').markerSize == 4
    assert [threshold_window(cell) for cell in (1.0, 6.0, 16.7, 100.0)] == [3, 5, 13, 23]


def test_a_colour_or_16_bit_frame_is_refused():
    with pytest.raises(ValueError, match='2-D uint8 grayscale'):
        MarkerDetector().detect(np.zeros((10, 10, 3), np.uint8))
    assert quadrilateral_side(np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)) == 2.0


def test_a_marker_whose_margin_leaves_the_frame_has_no_outline():
    renderer = MarkerRenderer()
    # The core's black square ends 5 px from the right edge: inside, but not the 7.5 px of
    # margin its edge profiles reach out to.
    edge_position = (renderer.view.width - 1 - 55 - renderer.view.rail_origin[0]) * renderer.view.metres_per_pixel
    detection = MarkerDetector().detect(frame(renderer, core=edge_position))
    assert detection.housing.outline is not None
    assert detection.core.outline is None and detection.core.side is None
    assert np.isnan(detection.core.edge_points[1]).all()  # the right edge's profiles
    assert np.isfinite(detection.core.edge_points[0]).all()


@pytest.mark.parametrize('gap', [0, 2, 5, 8, 12, 20])  # px between the white margin and the edges
def test_markers_whose_margin_nears_the_image_edge_are_found(gap):
    # OpenCV's detector alone misses them at gaps of 2-8 px (detection.BORDER_PAD).
    paper = 100.0 * 8 / 6  # px: the 20 mm marker with its margin at 0.2 mm/px
    height = int(paper) + 2 * gap + 1
    renderer = MarkerRenderer(view=CameraView(width=480, height=height, rail_origin=(30.0 + paper / 2, height / 2)))
    detection = MarkerDetector().detect(frame(renderer, 0.0, 0.040))
    assert detection.housing is not None and detection.core is not None
    assert detection.housing.side == pytest.approx(100.0, abs=0.05)
