"""Video files through OpenCV: frame times, a given frame rate, damaged files, bad times."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from capsubot_tracker.pipeline import MarkerTracker, TrackerConfig
from capsubot_tracker.rendering import MarkerRenderer
from capsubot_tracker.video import VideoError, VideoSource

FRAMES, FPS = 40, 240.0


@pytest.fixture(scope='module')
def renderer():
    return MarkerRenderer()


def write_video(path, renderer, fourcc, fps=FPS, frames=FRAMES):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (640, 240), isColor=False)
    assert writer.isOpened()
    for k in range(frames):
        writer.write(renderer.render(np.array([0.010 + 0.0002 * k]), np.array([0.050])))
    writer.release()
    return path


@pytest.mark.parametrize('name, fourcc', [('run.avi', 'FFV1'), ('run.mp4', 'mp4v'), ('run.avi', 'MJPG')])
def test_frames_and_their_container_times(tmp_path, renderer, name, fourcc):
    path = write_video(tmp_path / name, renderer, fourcc)
    with VideoSource(path) as video:
        frames = list(video.frames())
        assert (video.width, video.height, video.fps) == (640, 240, FPS)
    assert [f.index for f in frames] == list(range(FRAMES))
    np.testing.assert_allclose([f.stamp_ns for f in frames], np.arange(FRAMES) * 1e9 / FPS, atol=1e3)
    assert frames[0].gray.shape == (240, 640) and frames[0].gray.dtype == np.uint8
    assert video.report.time_source == 'container' and video.report.problems() == []


def test_tracked_from_a_lossless_file(tmp_path, renderer):
    path = write_video(tmp_path / 'run.avi', renderer, 'FFV1')
    tracker = MarkerTracker(TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.1)))
    with VideoSource(path) as video:
        housing = [tracker.process(f.gray, f.stamp_ns).housing for f in video.frames()]
    np.testing.assert_allclose(housing, 0.010 + 0.0002 * np.arange(FRAMES), atol=2e-5)


def test_a_given_frame_rate_times_frames_by_their_number(tmp_path, renderer):
    path = write_video(tmp_path / 'run.mp4', renderer, 'mp4v', fps=30.0)  # a slow-motion export
    with VideoSource(path, fps=240.0) as video:
        stamps = [f.stamp_ns for f in video.frames()]
    assert stamps[:3] == [0, 4_166_666, 8_333_333] and stamps[-1] == (FRAMES - 1) * 10**9 // 240
    assert video.report.time_source == 'fps'
    with pytest.raises(ValueError, match=r'fps must be in \(0, 100000\] Hz'):
        VideoSource(path, fps=0.0)


def test_a_truncated_file_keeps_its_frames_and_says_so(tmp_path, renderer):
    path = write_video(tmp_path / 'run.avi', renderer, 'FFV1')
    data = path.read_bytes()
    cut = tmp_path / 'cut.avi'
    cut.write_bytes(data[:len(data) * 6 // 10])
    with VideoSource(cut) as video:
        frames = list(video.frames())
    assert 0 < len(frames) < FRAMES and video.report.truncated
    assert video.report.problems() == [f'{cut}: truncated or damaged: decoding stopped after {len(frames)} '
                                       f'of the {FRAMES} frames its container declares']


def test_a_file_cut_before_its_index_or_not_a_video_is_an_error(tmp_path, renderer):
    path = write_video(tmp_path / 'run.mp4', renderer, 'mp4v')  # mp4v writes its index last
    cut = tmp_path / 'cut.mp4'
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    noise = tmp_path / 'noise.avi'
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 100_000, dtype=np.uint8).tobytes())
    for bad in (cut, noise):
        with pytest.raises(VideoError, match=f'video {bad}: cannot open it: not a video that FFmpeg can decode'):
            VideoSource(bad)
    with pytest.raises(VideoError, match='no such file'):
        VideoSource(tmp_path / 'missing.mp4')


class ReplayedCapture:
    """Stands in for cv2.VideoCapture: frames with the container times (ms) given."""

    def __init__(self, times_ms, declared):
        self.times_ms, self.declared, self.position = list(times_ms), declared, -1

    def read(self):
        self.position += 1
        if self.position >= len(self.times_ms):
            return False, None
        return True, np.full((8, 8, 3), self.position, np.uint8)

    def get(self, prop):
        return {cv2.CAP_PROP_POS_MSEC: self.times_ms[max(self.position, 0)] if self.times_ms else 0.0,
                cv2.CAP_PROP_FRAME_COUNT: self.declared, cv2.CAP_PROP_FPS: 100.0,
                cv2.CAP_PROP_FRAME_WIDTH: 8, cv2.CAP_PROP_FRAME_HEIGHT: 8}[prop]

    def release(self):
        pass


def test_frames_whose_time_does_not_increase_are_skipped_and_reported():
    video = VideoSource.from_capture(ReplayedCapture([0, 10, 20, 20, 15, 30, 40], declared=7), 'phone.mp4')
    frames = list(video.frames())
    assert [f.index for f in frames] == [0, 1, 2, 5, 6]
    assert [f.stamp_ns for f in frames] == [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000]
    assert video.report.problems() == [
        'phone.mp4: 2 frames skipped, their time not after the frame before (frames 3, 4) '
        '(give the frame rate to time frames by their number)']
    assert not video.report.truncated


def test_a_file_that_decodes_no_frame_is_an_error():
    video = VideoSource.from_capture(ReplayedCapture([], declared=0), 'empty.mp4')
    with pytest.raises(VideoError, match=r'empty\.mp4: no frame could be decoded'):
        list(video.frames())


def test_a_device_is_timed_by_the_clock_when_grabbed():
    ticks = iter([5_000, 9_000, 13_000])
    video = VideoSource.from_capture(ReplayedCapture([0, 0, 0], declared=-1), '/dev/video0', is_device=True,
                                     clock=lambda: next(ticks))
    assert [f.stamp_ns for f in video.frames()] == [5_000, 9_000, 13_000]
    assert video.report.time_source == 'clock' and video.report.frames_declared is None


def test_a_missing_device_is_an_error():
    with pytest.raises(VideoError, match='camera /dev/video97: cannot open it'):
        VideoSource('/dev/video97')
