"""capsubot track's core (video_bag.track_video): a rendered video to a bag of capsubot/tracking,
merged with a recording of the run; the CSV and the previews; damaged and untrackable videos."""
from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from capsubot_bag import rosbag2
from capsubot_bag.analysis.loading import decoded_messages
from capsubot_sim.sample_encoding import TRACKING_FIELDS, HeaderedEncoder
from capsubot_tracker.detection import MarkerLayout
from capsubot_tracker.pipeline import TrackerConfig
from capsubot_tracker.rendering import CameraView, MarkerRenderer, Occlusion, SimulatedCamera
from capsubot_tracker.video import VideoError
from capsubot_tracker.video_bag import TrackVideoError, TrackVideoJob, track_video

FPS, FRAMES = 120.0, 60
OCCLUDED = Occlusion('core', 0.2, 0.3)  # frames 24..35


def film(path, layout=None, fourcc='FFV1'):
    """A housing moving at 20 mm/s, the core 35 mm ahead, the core covered for 0.1 s."""
    renderer = MarkerRenderer(layout, CameraView(width=400, height=160, rail_origin=(90.0, 80.0)))
    camera = SimulatedCamera(renderer, lambda t: (0.020 * t, 0.020 * t + 0.035), fps=FPS, exposure=0.0,
                             occlusions=(OCCLUDED,), noise=1.0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (400, 160), isColor=False)
    frames = list(camera.frames(FRAMES))
    for frame in frames:
        writer.write(frame.image)
    writer.release()
    return renderer, frames


@pytest.fixture(scope='module')
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp('video') / 'run.avi'
    renderer, frames = film(path)
    return path, TrackerConfig(rail_calibration=renderer.rail_calibration(0.0, 0.05)), frames


def tracking(bag, topic='/capsubot/tracking'):
    return [(log_time, message) for _, log_time, message in decoded_messages(bag, [topic])]


def test_each_frame_with_both_markers_is_one_message_at_its_time(tmp_path, video):
    path, config, frames = video
    report = track_video(TrackVideoJob(str(path), str(tmp_path / 'out'), csv=str(tmp_path / 'run.csv'),
                                       progress=False), config)
    visible = [f for f in frames if f.core_visible and f.housing_visible]
    assert report.positions == len(visible) == FRAMES - 12 and report.frames == FRAMES
    assert not report.truncated and report.problems == []
    messages = tracking(tmp_path / 'out')
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in messages]
    assert stamps == [log_time for log_time, _ in messages] == [f.stamp_ns for f in visible]
    np.testing.assert_allclose([m.housing for _, m in messages], [f.housing for f in visible], atol=2e-5)
    np.testing.assert_allclose([m.core for _, m in messages], [f.core for f in visible], atol=2e-5)
    assert {m.header.frame_id for _, m in messages} == {'rail'}
    [topic] = rosbag2.read_topics(tmp_path / 'out')
    assert topic.offered_qos_profiles[0]['reliability'] == 'reliable'
    rows = list(csv.DictReader(open(tmp_path / 'run.csv')))
    assert len(rows) == FRAMES
    covered = [row for row in rows if OCCLUDED.start <= float(row['time_s']) < OCCLUDED.stop]
    assert len(covered) == 12 and all(row['core_m'] == '' and row['housing_m'] for row in covered)
    assert all('core marker (id 1)' in row['problem'] for row in covered)


def test_the_run_is_merged_its_tracking_replaced_and_the_time_shifted(tmp_path, video):
    path, config, frames = video
    run = tmp_path / 'run'
    encoder = HeaderedEncoder('rail', TRACKING_FIELDS)
    start_ns = 50 * 10**9
    with rosbag2.BagWriter(run) as writer:
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'))
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/sim_tracking', 'capsubot_msgs/msg/Tracking'))
        for k in range(10):
            t = start_ns + k * 100_000_000

            class Sample:
                time_ns, housing, core = np.array([t]), np.array([9.0]), np.array([9.0])
            [data] = encoder.encode(Sample)
            writer.write('/capsubot/tracking', data, t)
            writer.write('/capsubot/sim_tracking', data, t)
    out = tmp_path / 'out'
    report = track_video(TrackVideoJob(str(path), str(out), run=str(run), start_time=50.0, progress=False),
                         config)
    assert (report.copied, report.replaced) == (10, 10)
    messages = tracking(out)
    assert len(messages) == report.positions and all(m.housing < 1.0 for _, m in messages), 'replaced'
    assert messages[0][0] == start_ns + frames[0].stamp_ns
    assert len(tracking(out, '/capsubot/sim_tracking')) == 10
    log_times = [m.log_time for m in rosbag2.read_messages(out)]
    assert log_times == sorted(log_times)
    assert rosbag2.read_metadata(out)['custom_data']['video_start_time_s'] == '50.000000000'


def test_the_previews_are_written(tmp_path, video):
    path, config, _ = video
    track_video(TrackVideoJob(str(path), str(tmp_path / 'a'), preview=str(tmp_path / 'strip.png'),
                              progress=False), config)
    strip = cv2.imread(str(tmp_path / 'strip.png'))
    assert strip.shape == (6 * 160 + 5 * 4, 400, 3)
    track_video(TrackVideoJob(str(path), str(tmp_path / 'b'), preview=str(tmp_path / 'annotated.avi'),
                              progress=False), config)
    capture = cv2.VideoCapture(str(tmp_path / 'annotated.avi'))
    assert capture.get(cv2.CAP_PROP_FRAME_COUNT) == FRAMES
    with pytest.raises(ValueError, match='must end in .png, .mp4, .avi'):
        TrackVideoJob(str(path), str(tmp_path / 'c'), preview=str(tmp_path / 'strip.jpg'))


def test_a_truncated_video_keeps_the_frames_before_the_damage(tmp_path, video):
    path, config, _ = video
    cut = tmp_path / 'cut.avi'
    cut.write_bytes(path.read_bytes()[:path.stat().st_size * 6 // 10])
    report = track_video(TrackVideoJob(str(cut), str(tmp_path / 'out'), progress=False), config)
    assert report.truncated and 0 < report.frames < FRAMES
    assert 'truncated or damaged' in report.problems[0] and 'warning: ' in report.summary()
    assert len(tracking(tmp_path / 'out')) == report.positions


def test_a_video_without_both_markers_writes_nothing_and_names_the_dictionary_seen(tmp_path):
    path = tmp_path / 'other.avi'
    film(path, MarkerLayout(dictionary='6X6_50'))
    with pytest.raises(TrackVideoError, match=r'no frame of 60 showed both markers, nothing written.*'
                                              r'markers of 6X6_100 \(ids 0, 1\)'):
        track_video(TrackVideoJob(str(path), str(tmp_path / 'out'), progress=False), TrackerConfig())
    assert not (tmp_path / 'out').exists()


def test_an_existing_output_or_a_missing_video_is_refused(tmp_path, video):
    path, config, _ = video
    (tmp_path / 'out').mkdir()
    with pytest.raises(TrackVideoError, match='already exists'):
        track_video(TrackVideoJob(str(path), str(tmp_path / 'out'), progress=False), config)
    with pytest.raises(VideoError, match='no such file'):
        track_video(TrackVideoJob(str(tmp_path / 'missing.mp4'), str(tmp_path / 'new'), progress=False), config)
    assert not (tmp_path / 'new').exists()
