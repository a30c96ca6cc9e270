"""The simulated camera fed by capsubot/state, and the two nodes' parameter tables."""
from __future__ import annotations

import numpy as np
import pytest

from capsubot_common.parameters import ParameterError
from capsubot_tracker import camera_sim_parameters, tracker_parameters
from capsubot_tracker.camera_sim import MAX_STATE_GAP, CameraSimulation
from capsubot_tracker.detection import MarkerLayout
from capsubot_tracker.image_encodings import WRITABLE_ENCODINGS, gray_to_image, image_to_gray
from capsubot_tracker.pipeline import MarkerTracker, TrackerConfig
from capsubot_tracker.rendering import CameraView

MS = 1_000_000  # ns


def simulation(**options):
    view = CameraView(width=400, height=160, rail_origin=(70.0, 80.0))
    return CameraSimulation(MarkerLayout(), view, fps=options.pop('fps', 240.0),
                            exposure=options.pop('exposure', 0.001), housing_offset=0.005,
                            core_offset=0.035, **options)


def states(seconds, rate=1000.0, start=0.0):
    """A housing moving at 10 mm/s and a core oscillating by +-2 mm at 10 Hz: (ns, x, xi)."""
    times = start + np.arange(round(seconds * rate)) / rate
    return [(round(t * 1e9), 0.010 * t, 0.002 * np.sin(2 * np.pi * 10 * t)) for t in times]


def test_frames_are_rendered_once_their_exposure_is_covered_at_the_frame_times():
    camera = simulation()
    frames = [f for sample in states(0.5) for f in camera.add_state(*sample)]
    # Frame k is exposed over k / 240 s +- 0.5 ms: the first is frame 1 (frame 0 would need states
    # from -0.5 ms); the last is covered by the state at 499 ms.
    indexes = [f.index for f in frames]
    assert indexes == list(range(1, 119 + 1))
    assert [f.stamp_ns for f in frames] == [round(k / 240.0 * 1e9) for k in indexes]
    middle = frames[60]
    t = middle.stamp_ns * 1e-9
    assert middle.housing == pytest.approx(0.010 * t + 0.005, abs=1e-9)
    assert middle.core == pytest.approx(0.010 * t + 0.002 * np.sin(2 * np.pi * 10 * t) + 0.035, abs=2e-7)
    assert camera.rendered == len(frames) and camera.skipped == 0


def test_the_rendered_frames_track_back_to_the_positions():
    camera = simulation(noise=2.0)
    tracker = MarkerTracker(TrackerConfig(rail_calibration=camera.renderer.rail_calibration(0.0, 0.05)))
    errors = []
    for sample in states(0.4):
        for frame in camera.add_state(*sample):
            result = tracker.process(frame.image, frame.stamp_ns)
            errors += [result.housing - frame.housing, result.core - frame.core]
    assert len(errors) == 2 * 95 and np.sqrt(np.mean(np.square(errors))) < 2e-5


def test_a_gap_in_the_states_skips_its_frames_and_time_going_back_starts_afresh():
    camera = simulation()
    before = [f for sample in states(0.1) for f in camera.add_state(*sample)]
    gap_end = 0.1 + 2 * MAX_STATE_GAP
    after = [f for sample in states(0.1, start=gap_end) for f in camera.add_state(*sample)]
    assert camera.skipped > 0
    exposures = [(f.stamp_ns * 1e-9 - 0.0005, f.stamp_ns * 1e-9 + 0.0005) for f in before + after]
    assert not [e for e in exposures if e[1] > 0.0995 and e[0] < gap_end], 'no frame across the gap'
    assert after[0].index == before[-1].index + 1 + camera.skipped
    again = [f for sample in states(0.05) for f in camera.add_state(*sample)]
    assert camera.restarts == 1 and again[0].index == 1


@pytest.mark.parametrize('encoding', WRITABLE_ENCODINGS)
def test_every_writable_encoding_reads_back_to_the_same_grey(encoding):
    gray = np.random.default_rng(3).integers(0, 256, (7, 10), dtype=np.uint8)
    data, step = gray_to_image(gray, encoding)
    back = image_to_gray(data, encoding, 10, 7, step)
    if encoding in ('bgr8', 'rgb8'):  # BT.601 luma of a grey pixel is the grey, rounded
        np.testing.assert_allclose(back, gray, atol=1)
    else:
        np.testing.assert_array_equal(back, gray)


def test_camera_sim_parameters_make_the_camera_and_refuse_an_exposure_longer_than_a_frame():
    values = camera_sim_parameters.PARAMETERS.defaults()
    values.update(occluded_marker='core', occlusion_start=1.0, occlusion_duration=0.5, lighting_gain=0.5,
                  lighting_time=2.0)
    camera = camera_sim_parameters.camera_simulation(values)
    assert (camera.camera.fps, camera.core_offset) == (240.0, 0.035)
    assert [(o.marker, o.start, o.stop) for o in camera.camera.occlusions] == [('core', 1.0, 1.5)]
    assert [(s.time, s.gain) for s in camera.camera.lighting] == [(2.0, 0.5)]
    values['exposure'] = 0.005
    with pytest.raises(ValueError, match='exposure = 0.005: must be at most 1 / fps'):
        camera_sim_parameters.camera_simulation(values)


def test_the_tracker_parameters_make_its_config_and_check_its_files(tmp_path):
    values = tracker_parameters.PARAMETERS.defaults()
    config = tracker_parameters.tracker_config(values)
    assert config.rail_calibration is None and config.layout.dictionary == '4X4_50'
    assert config.rate_requirement.minimum_rate == pytest.approx(4 / 0.030)
    values.update(housing_id=60)
    with pytest.raises(ValueError, match=r'housing_id must be an integer in \[0, 49\]'):
        tracker_parameters.tracker_config(values)
    values.update(housing_id=0, use_camera_info=True, camera_info_file='lens.yaml')
    with pytest.raises(ValueError, match='choose one'):
        tracker_parameters.tracker_config(values)
    assert [tracker_parameters.source_kind(s) for s in ('', '/dev/video0', '2', 'run.mp4')] == [
        'topic', 'device', 'device', 'file']


def test_a_tracker_parameter_file_is_read_as_the_node_reads_it(tmp_path):
    camera = tmp_path / 'camera.yaml'
    camera.write_text('/**/tracker_node:\n  ros__parameters:\n    dictionary: 5X5_100\n    core_id: 7\n'
                      '    use_sim_time: false\n')
    values = tracker_parameters.values_from_file(str(camera))
    assert (values['dictionary'], values['core_id'], values['housing_id']) == ('5X5_100', 7, 0)
    camera.write_text('tracker_node:\n  ros__parameters:\n    core_marker_sides: 0.02\n')
    with pytest.raises(ParameterError, match='did you mean core_marker_side'):
        tracker_parameters.values_from_file(str(camera))
    camera.write_text('tracker_node:\n  ros__parameters:\n    core_marker_side: 2\n')
    with pytest.raises(ParameterError, match='a double needs a decimal point'):
        tracker_parameters.values_from_file(str(camera))
    camera.write_text('tracker:\n  ros__parameters:\n    core_id: 2\n')
    with pytest.raises(ParameterError, match='no section for node /tracker_node'):
        tracker_parameters.values_from_file(str(camera))
