"""The tracking pipeline on rendered films of a simulated run: accuracy, absent positions,
refused frames and the health counters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from capsubot_tracker.calibration_files import CameraCalibration
from capsubot_tracker.health import RateRequirement
from capsubot_tracker.pipeline import MarkerTracker, TrackerConfig
from capsubot_tracker.rendering import CameraView, LightingStep, MarkerRenderer, Occlusion, SimulatedCamera

MM = 1e-3
SCALE = 0.0002  # m/px: 0.2 mm per pixel
RUN = 1.8       # s filmed of the simulated run
OCCLUSION = Occlusion('core', 0.6, 1.1)  # 0.5 s


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def film(trajectory, *, width, height, fps, exposure, rail_angle=0.0, lens=None, **camera):
    view = CameraView(width=width, height=height, metres_per_pixel=SCALE,
                      rail_origin=(100.0, height / 2.0), rail_angle=rail_angle)
    renderer = MarkerRenderer(view=view, lens=lens)
    return renderer, SimulatedCamera(renderer, trajectory, fps=fps, exposure=exposure, seed=7, **camera)


HARSH = {'noise': 2.5, 'lighting': (LightingStep(1.3, 0.55),), 'occlusions': (OCCLUSION,)}


@pytest.mark.parametrize('width, height, fps, exposure', [
    (640, 240, 240.0, 0.001),
    (960, 360, 120.0, 0.002),
    (1280, 480, 60.0, 0.002),
])
@pytest.mark.parametrize('scale_from', ['rail_calibration', 'markers'])
def test_positions_within_a_tenth_of_a_millimetre(simulated_run, track, width, height, fps, exposure,
                                                  scale_from):
    renderer, camera = film(simulated_run, width=width, height=height, fps=fps, exposure=exposure, **HARSH)
    config = (TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1))
              if scale_from == 'rail_calibration' else TrackerConfig())
    run = track(camera, MarkerTracker(config), round(RUN * fps))
    relative = scale_from == 'markers'
    for name in ('housing', 'core'):
        errors = run.errors(name, relative=relative)
        # Issue 19 asks for 0.1 mm; these films give ~0.006 mm RMS (0.03 px), so a tighter
        # bound catches a regression long before it reaches the acceptance limit.
        assert rms(errors) < 0.03 * MM, (name, rms(errors))
    # Every frame with the marker in view has a position (after the axis is known), and no
    # frame without it has one: the occluded core frames are absent, not zero or held.
    start = int(np.flatnonzero(np.isfinite(run.housing))[0])
    assert start <= (0 if scale_from == 'rail_calibration' else fps * 0.2)
    for name in ('housing', 'core'):
        measured = np.isfinite(getattr(run, name))[start:]
        np.testing.assert_array_equal(measured, run.visible(name)[start:])
    occluded = [i for i, f in enumerate(run.frames) if OCCLUSION.start <= f.stamp_ns * 1e-9 < OCCLUSION.stop]
    assert len(occluded) == round(0.5 * fps)
    assert np.all(np.isnan(run.core[occluded])) and np.all(np.isfinite(run.housing[occluded]))
    assert all('core marker (id 1)' in run.problems[i] for i in occluded)


def test_lens_distortion_is_removed_with_the_camera_calibration(simulated_run, track):
    lens = CameraCalibration(640, 240, np.array([[700.0, 0, 320], [0, 700.0, 120], [0, 0, 1]]),
                             'plumb_bob', np.array([-0.25, 0.08, 0.0005, -0.0003, 0.0]))
    renderer, camera = film(simulated_run, width=640, height=240, fps=240.0, exposure=0.001, lens=lens,
                            noise=2.0)
    calibration = renderer.rail_calibration(0.0, 0.1)  # read off the distorted frames
    frames = round(1.0 * 240)
    corrected = track(camera, MarkerTracker(TrackerConfig(rail_calibration=calibration,
                                                          camera_calibration=lens)), frames)
    uncorrected = track(camera, MarkerTracker(TrackerConfig(rail_calibration=calibration)), frames)
    for name in ('housing', 'core'):
        assert rms(corrected.errors(name)) < 0.05 * MM
        assert rms(uncorrected.errors(name)) > 4 * rms(corrected.errors(name))


def test_a_tilted_rail_gives_its_axis_from_the_motion(simulated_run, track):
    angle = math.radians(8.0)
    _, camera = film(simulated_run, width=800, height=300, fps=240.0, exposure=0.001,
                     rail_angle=angle, noise=2.0)
    tracker = MarkerTracker(TrackerConfig())
    run = track(camera, tracker, round(1.2 * 240))
    direction = tracker.axis.direction
    # Fixed after 3 mm of travel: within 0.3 deg, which moves positions by less than 2e-5 of
    # the distance from the origin (1 - cos) plus 5e-3 of a marker's distance across the axis.
    assert math.atan2(direction[1], direction[0]) == pytest.approx(angle, abs=math.radians(0.3))
    assert tracker.metres_per_pixel == pytest.approx(SCALE, rel=5e-4)
    for name in ('housing', 'core'):
        assert rms(run.errors(name, relative=True)) < 0.1 * MM
    reversed_run = track(camera, MarkerTracker(TrackerConfig(axis_reversed=True)), round(0.6 * 240))
    travelled = reversed_run.housing[np.isfinite(reversed_run.housing)]
    assert travelled[-1] - travelled[0] < -0.005  # the housing travels towards +x: negative


def test_until_the_axis_is_known_no_position_is_given(simulated_run):
    _, camera = film(simulated_run, width=640, height=240, fps=240.0, exposure=0.001)
    tracker = MarkerTracker(TrackerConfig(axis_min_travel=0.004))
    first = tracker.process(camera.frame(0).image, camera.frame(0).stamp_ns)
    assert first.housing is None and first.core is None
    assert 'rail axis not known yet' in first.problem and '4.00 mm needed' in first.problem
    assert first.detection.housing is not None and first.detection.core is not None


def static_camera(width=640, height=240, **camera):
    renderer = MarkerRenderer(view=CameraView(width=width, height=height))
    return renderer, SimulatedCamera(renderer, lambda t: (np.full_like(t, 0.01), np.full_like(t, 0.05)),
                                     fps=240.0, exposure=0.0, **camera)


def test_a_stamp_not_after_the_previous_is_refused():
    renderer, camera = static_camera()
    tracker = MarkerTracker(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1)))
    image = camera.frame(0).image
    assert tracker.process(image, 1_000_000).housing == pytest.approx(0.01, abs=1e-5)
    for stamp in (1_000_000, 999_999):
        result = tracker.process(image, stamp)
        assert result.housing is None and result.core is None and result.detection is None
        assert 'not after the previous frame' in result.problem
    assert tracker.process(image, 1_000_001).housing is not None
    statistics = tracker.statistics()
    assert (statistics.frames, statistics.rejected_frames, statistics.both_found) == (4, 2, 2)


def test_a_restarted_stream_is_tracked_again_from_its_new_stamps():
    renderer, camera = static_camera()
    tracker = MarkerTracker(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1)))
    image = camera.frame(0).image
    for stamp in (5_000_000_000, 5_004_166_667):
        tracker.process(image, stamp)
    assert tracker.process(image, 1_000).housing is None  # the clock jumped back: refused
    tracker.restart()
    assert tracker.process(image, 1_000).housing == pytest.approx(0.01, abs=1e-5)
    statistics = tracker.statistics()
    assert (statistics.frames, statistics.rejected_frames, statistics.dropped_frames) == (4, 1, 0)


def test_a_frame_of_another_size_than_the_calibration_is_refused():
    renderer, _ = static_camera()
    calibration = renderer.rail_calibration(0.0, 0.1)
    tracker = MarkerTracker(TrackerConfig(rail_calibration=calibration))
    _, other = static_camera(width=800, height=240)
    result = tracker.process(other.frame(0).image, 0)
    assert result.housing is None and 'frame is 800x240 px, the calibrations are 640x240 px' in result.problem


def test_calibrations_for_different_sizes_are_refused():
    renderer, _ = static_camera()
    lens = CameraCalibration(800, 600, np.eye(3), 'plumb_bob', np.zeros(5))
    with pytest.raises(ValueError, match='different image sizes'):
        TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1), camera_calibration=lens)


def test_health_counts_rates_drops_and_warns_below_the_rate_rule():
    renderer, camera = static_camera(occlusions=(Occlusion('housing', 0.25, 0.75),))
    requirement = RateRequirement(shortest_period=0.030, samples_per_period=4.0)
    assert requirement.minimum_rate == pytest.approx(133.33, abs=0.01)
    tracker = MarkerTracker(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1),
                                          rate_requirement=requirement, health_window=0.5))
    dropped = {30, 31, 32, 100}
    for frame in camera.frames(240):
        if frame.index not in dropped:
            tracker.process(frame.image, frame.stamp_ns)
        if frame.index == 55:
            healthy = tracker.statistics()
    assert healthy.rate_ok is True and healthy.tracking_rate > 200
    statistics = tracker.statistics()  # the last 0.5 s: housing hidden until 0.75 s
    assert statistics.frames == 236 and statistics.dropped_frames == 4
    assert statistics.housing_found == 236 - 119  # hidden in [0.25, 0.75) s: 120 frames, one dropped
    assert statistics.rate_ok is False
    assert statistics.tracking_rate == pytest.approx(240 * (1.0 - 0.75) / 0.5, rel=0.03)
    assert 'below the 133 /s' in statistics.rate_message()
    assert statistics.latency_p50 > 0 and statistics.latency_p99 >= statistics.latency_p50
    assert statistics.metres_per_pixel == pytest.approx(SCALE)
