"""What tracker_node does with a stream of frames (TrackingSession): which frames give a
message, the counters, and the status it puts on /diagnostics for each kind of bad input."""
from __future__ import annotations

import numpy as np
import pytest

from capsubot_tracker.calibration_files import camera_info_calibration
from capsubot_tracker.detection import MarkerLayout
from capsubot_tracker.image_encodings import gray_to_image
from capsubot_tracker.pipeline import TrackerConfig
from capsubot_tracker.rendering import CameraView, MarkerRenderer, Occlusion, SimulatedCamera
from capsubot_tracker.tracker_session import ERROR, OK, STREAM_RESTART_FRAMES, WARN, TrackingSession

S = 1_000_000_000  # ns


def camera(layout=None, **options):
    """A still robot (housing at 10 mm, core at 40 mm) filmed at 240 fps."""
    renderer = MarkerRenderer(layout, CameraView(width=400, height=120, rail_origin=(70.0, 60.0)))
    still = SimulatedCamera(renderer, lambda t: (np.full_like(t, 0.010), np.full_like(t, 0.040)),
                            fps=240.0, exposure=0.0, **options)
    return renderer, still


@pytest.fixture
def session():
    renderer, _ = camera()
    return TrackingSession(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.05)),
                           '/image_raw', now_ns=0)


def feed(session, frames, *, encoding='mono8', received_ns=None):
    results = []
    for frame in frames:
        data, step = gray_to_image(frame.image, encoding)
        height, width = frame.image.shape
        results.append(session.message_frame(data, encoding, width, height, step, False, frame.stamp_ns,
                                              frame.stamp_ns if received_ns is None else received_ns))
    return results


@pytest.mark.parametrize('encoding', ['mono8', 'bgr8', 'rgb8', 'yuv422', 'yuyv'])
def test_each_frame_with_both_markers_gives_a_position_in_metres(session, encoding):
    _, still = camera()
    results = feed(session, still.frames(48), encoding=encoding)
    assert all(TrackingSession.publishable(r) for r in results)
    assert results[-1].housing == pytest.approx(0.010, abs=2e-5)
    assert results[-1].core == pytest.approx(0.040, abs=2e-5)
    status = session.status(results[-1].stamp_ns)
    assert status.level == OK, status.message
    assert '240.0 positions/s of 240.0 frames/s' in status.message
    assert status.values['scale_from'] == 'rail calibration'
    assert status.values['processed_until_s'] == f'{47 / 240:.9f}'
    assert float(status.values['tracking_rate_hz']) == pytest.approx(240.0)


def test_a_frame_with_one_marker_gives_no_message_and_the_status_says_which(session):
    _, covered = camera(occlusions=(Occlusion('core', 0.0, 10.0),))
    results = feed(session, covered.frames(24))
    assert not any(TrackingSession.publishable(r) for r in results)
    assert all(r.housing is not None and r.core is None for r in results)
    status = session.status(results[-1].stamp_ns)
    assert status.level == WARN
    assert 'below the 133 /s' in status.message and 'core marker (id 1)' in status.message
    assert status.values['core_found'] == '0' and status.values['housing_found'] == '24'


def test_an_unknown_encoding_is_unreadable_named_and_gives_nothing(session):
    _, still = camera()
    frame = still.frame(0)
    result = session.message_frame(frame.image.tobytes(), 'bayer_rggb8', 400, 120, 400, False, 0, 0)
    assert result is None
    status = session.status(0)
    assert status.level == WARN
    assert "1 frames unreadable: image encoding 'bayer_rggb8' is not supported" in status.message
    assert status.values['frames_unreadable'] == '1'
    short = session.message_frame(b'\0' * 100, 'mono8', 400, 120, 400, False, 1, 1)
    assert short is None and 'needs 48000 B, the data has 100' in session.status(1).message
    assert session.status(2).level == OK or 'unreadable' not in session.status(2).message


def test_a_stamp_that_goes_back_is_refused_and_a_new_stream_is_taken_after_a_while(session):
    _, still = camera(start_time=10.0)
    frames = list(still.frames(4))
    feed(session, frames)
    late = frames[1]
    [result] = feed(session, [late])
    assert result.housing is None and result.detection is None
    status = session.status(0)
    assert status.level == WARN and '1 frames refused: stamp' in status.message
    assert 'is not after the previous frame' in status.message
    assert TrackingSession.publishable(feed(session, [still.frame(4)])[0])
    # A camera driver restarted: its clock starts again from zero. Refused for a while, then
    # tracked as a new stream (never every frame from then on).
    restarted = [SimulatedCamera(still.renderer, still.trajectory, fps=240.0, exposure=0.0).frame(k)
                 for k in range(STREAM_RESTART_FRAMES + 5)]
    results = feed(session, restarted)
    assert not any(TrackingSession.publishable(r) for r in results[:STREAM_RESTART_FRAMES - 1])
    assert all(TrackingSession.publishable(r) for r in results[STREAM_RESTART_FRAMES - 1:])
    assert f'stamps went back for {STREAM_RESTART_FRAMES} frames in a row' in session.status(0).message
    assert session.processed_until_ns == restarted[-1].stamp_ns


def test_markers_of_another_dictionary_are_named():
    _, other = camera(MarkerLayout(dictionary='5X5_50'))
    session = TrackingSession(TrackerConfig(), '/image_raw', now_ns=0)
    results = feed(session, other.frames(5))
    assert not any(TrackingSession.publishable(r) for r in results)
    status = session.status(0)
    assert status.level == WARN
    assert 'no marker found in 5 frames' in status.message
    assert 'markers of another dictionary are in view: 5X5_100 (ids 0, 1), 5X5_1000 (ids 0, 1)' in status.message
    assert '5X5_50 (ids 0, 1)' in status.message


def test_frames_wait_for_camera_info_and_an_uncalibrated_camera_means_no_lens():
    renderer, still = camera()
    session = TrackingSession(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.05)),
                              '/image_raw', wait_for_camera_info=True, now_ns=0)
    assert feed(session, still.frames(3)) == [None, None, None]
    status = session.status(0)
    assert status.level == WARN and 'waiting for camera_info (3 frames not tracked yet)' in status.message
    session.camera_info(camera_info_calibration(400, 120, [0.0] * 9, [], 'plumb_bob'))
    assert session.lens == 'none (camera_info has no calibration)'
    [result] = feed(session, [still.frame(3)])
    assert TrackingSession.publishable(result)


def test_a_calibrated_camera_info_gives_the_lens():
    k = [300.0, 0.0, 200.0, 0.0, 300.0, 60.0, 0.0, 0.0, 1.0]
    lens = camera_info_calibration(400, 120, k, [-0.2, 0.05, 0.0, 0.0, 0.0], 'plumb_bob')
    assert lens is not None and lens.distortion_model == 'plumb_bob'
    session = TrackingSession(TrackerConfig(), '/image_raw', wait_for_camera_info=True, now_ns=0)
    session.camera_info(lens)
    assert session.lens == 'camera_info' and session.tracker.config.camera_calibration is lens
    with pytest.raises(ValueError, match='camera_info: distortion_model plumb_bob needs 5'):
        camera_info_calibration(400, 120, k, [0.1, 0.2], 'plumb_bob')


def test_no_frame_is_said_and_a_failed_source_is_an_error(session):
    assert session.status(1 * S).level == OK or 'no frame' not in session.status(1 * S).message
    status = session.status(3 * S)
    assert status.level == WARN and 'no frame from /image_raw yet' in status.message
    _, still = camera()
    feed(session, [still.frame(0)], received_ns=3 * S)
    assert 'no frame from /image_raw for 2.5 s' in session.status(int(5.5 * S)).message
    session.fail_source('video run.mp4: truncated or damaged: decoding stopped after 10 of the 20 frames')
    status = session.status(6 * S)
    assert status.level == ERROR and 'truncated or damaged' in status.message


def test_a_video_that_ended_whole_says_so():
    renderer, still = camera()
    session = TrackingSession(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.05)), 'run.mp4',
                              now_ns=0)
    feed(session, still.frames(10))
    session.end_of_source([], 10)
    status = session.status(100 * S)
    assert status.level == OK and status.message == 'run.mp4 ended after 10 frames'
