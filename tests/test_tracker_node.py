"""tracker_node in its own process over DDS: image_raw in (every encoding a camera driver sends),
capsubot/tracking out at the frames' stamps, /diagnostics, bad input, camera_info, and a video
file or a missing device as the source."""
from __future__ import annotations

import array
import time

import cv2
import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

from capsubot_msgs.msg import Tracking
from capsubot_tracker.detection import MarkerLayout
from capsubot_tracker.image_encodings import gray_to_image
from capsubot_tracker.rendering import CameraView, MarkerRenderer, Occlusion, SimulatedCamera
from support.processes import NodeProcess, wait_for

TRACKING, DIAGNOSTICS = '/capsubot/tracking', '/diagnostics'
ENCODINGS = ('mono8', 'bgr8', 'rgb8', 'yuv422', 'yuyv')
FPS = 240.0
COVERED_FROM, COVERED_TO = 0.025, 0.05   # s after the start: the core covered in frames 6..11
WIDTH, HEIGHT = 400, 160
IMAGE_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


def camera(layout=None, start_time=1000.0):
    """The housing moving at 20 mm/s, the core oscillating 35 mm ahead of it."""
    renderer = MarkerRenderer(layout, CameraView(width=WIDTH, height=HEIGHT, rail_origin=(100.0, 80.0)))

    def trajectory(t):
        elapsed = t - start_time
        return 0.020 * elapsed, 0.020 * elapsed + 0.035 + 0.002 * np.sin(2 * np.pi * 8 * elapsed)
    covered = Occlusion('core', start_time + COVERED_FROM, start_time + COVERED_TO)
    return renderer, SimulatedCamera(renderer, trajectory, fps=FPS, exposure=0.001, noise=1.5,
                                     occlusions=(covered,), start_time=start_time)


def rail_file(tmp_path, renderer) -> str:
    calibration = renderer.rail_calibration(0.0, 0.05)
    path = tmp_path / 'rail.yaml'
    path.write_text(yaml.safe_dump({'image_width': WIDTH, 'image_height': HEIGHT,
                                    'point_a': list(calibration.point_a), 'point_b': list(calibration.point_b),
                                    'distance': calibration.distance}))
    return str(path)


def image_message(frame, encoding: str, stamp_ns: int | None = None) -> Image:
    data, step = gray_to_image(frame.image, encoding)
    message = Image(height=HEIGHT, width=WIDTH, encoding=encoding, step=step, data=array.array('B', data))
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(
        frame.stamp_ns if stamp_ns is None else stamp_ns, 10**9)
    message.header.frame_id = 'camera'
    return message


def start_tracker(tmp_path, **parameters) -> NodeProcess:
    return NodeProcess.node('capsubot_tracker', 'tracker_node', tmp_path,
                            parameters={'diagnostics_period': 0.1, **parameters}).start()


class Tracker:
    """The test's ends of a tracker_node: image_raw and camera_info out, tracking and its status in."""

    def __init__(self, client):
        self.client = client
        client.collect(Tracking, TRACKING, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        client.collect(DiagnosticArray, DIAGNOSTICS, 50)
        self.images = client.publisher(Image, '/image_raw', IMAGE_QOS)

    def connect(self) -> int:
        """Until the tracker takes frames (a best-effort reader misses what comes before it has
        matched the writer): blank frames stamped from 1 ns; how many it took."""
        self.client.wait_for_subscribers(self.images, timeout=30)
        blank = Image(height=HEIGHT, width=WIDTH, encoding='mono8', step=WIDTH,
                      data=array.array('B', bytes([110]) * (WIDTH * HEIGHT)))
        for stamp in range(1, 300):
            blank.header.stamp.nanosec = stamp
            self.images.publish(blank)
            if self.latest_values().get('frames', '0') != '0':
                break
            time.sleep(0.1)
        else:
            raise TimeoutError('the tracker took no frame in 30 s')
        reports = len(self.client.messages(DIAGNOSTICS))  # a status made after the last blank frame
        wait_for(lambda: len(self.client.messages(DIAGNOSTICS)) >= reports + 2, 10, what='two statuses')
        return int(self.latest_values()['frames'])

    def send(self, messages) -> None:
        """Each frame, again until the tracker says it has it (processed_until_s): a
        best-effort reader loses frames now and then on a busy machine, and which ones it gets
        must not depend on that."""
        for message in messages:
            stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9 - 1e-10
            for _ in range(20):
                self.images.publish(message)
                try:
                    wait_for(lambda stamp=stamp: self.processed_until() >= stamp, 1.0, what=f'the frame at {stamp} s')
                    break
                except TimeoutError:
                    continue
            else:
                raise AssertionError(f'the tracker did not take the frame at {stamp:.9f} s in 20 tries')

    def send_until(self, message, predicate, what):
        """A frame, again every 0.3 s until a status satisfies predicate(status, values)."""
        for _ in range(100):
            self.images.publish(message)
            try:
                return self.status(predicate, what, timeout=0.3)
            except AssertionError:
                continue
        return self.status(predicate, what, timeout=0.0)

    def processed_until(self) -> float:
        return float(self.latest_values().get('processed_until_s') or 0.0)

    def latest_values(self) -> dict:
        for array_message in reversed(self.client.messages(DIAGNOSTICS)):
            for status in array_message.status:
                if status.name == 'capsubot_tracker: tracker':
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def tracking(self) -> list:
        return self.client.messages(TRACKING)

    def status(self, predicate, what, timeout=20.0):
        """The newest tracker status satisfying predicate(status, values)."""
        def found():
            for array_message in reversed(self.client.messages(DIAGNOSTICS)):
                for status in array_message.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name == 'capsubot_tracker: tracker' and predicate(status, values):
                        return status, values
            return None
        try:
            return wait_for(found, timeout, what=what)
        except TimeoutError as error:
            raise AssertionError(f'{error}; the latest status: {self.latest_values()}') from None


def level(status) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


def test_every_frame_with_both_markers_gives_its_positions_at_its_stamp(tmp_path, ros_client):
    renderer, film = camera()
    node = start_tracker(tmp_path, rail_calibration=rail_file(tmp_path, renderer))
    tracker = Tracker(ros_client)
    try:
        warm_up = tracker.connect()
        frames = list(film.frames(24))
        tracker.send(image_message(f, ENCODINGS[f.index % len(ENCODINGS)]) for f in frames)
        # (A frame sent again because its first copy came late is refused: not after the last.)
        _, values = tracker.status(lambda s, v: int(v['frames']) - int(v['frames_refused']) == warm_up + 24,
                                   'the tracker to take 24 frames')
        visible = [f for f in frames if f.core_visible]
        wait_for(lambda: len(tracker.tracking()) >= len(visible), 10, what='the positions')
        received = tracker.tracking()
        assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in received] == \
            [f.stamp_ns for f in visible], 'one message per frame with both markers, none for the others'
        assert len(visible) == 24 - 6
        np.testing.assert_allclose([m.housing for m in received], [f.housing for f in visible], atol=3e-5)
        np.testing.assert_allclose([m.core for m in received], [f.core for f in visible], atol=3e-5)
        assert {m.header.frame_id for m in received} == {'rail'}
        status, values = tracker.status(lambda s, v: v['positions_published'] == str(len(visible)), 'counts')
        assert values['core_found'] == str(len(visible)) and values['housing_found'] == '24'
        assert values['frames_dropped'] == '0'
        assert status.hardware_id == '/tracker_node'
        assert float(values['metres_per_pixel']) == pytest.approx(0.0002, rel=1e-6)
        assert values['processed_until_s'] == f'{frames[-1].stamp_ns * 1e-9:.9f}'
        assert float(values['latency_p99_s']) > 0 and values['scale_from'] == 'rail calibration'
    finally:
        assert node.stop() == 0, node.output()


def test_bad_input_gives_no_position_and_a_status_that_says_why(tmp_path, ros_client):
    renderer, film = camera()
    node = start_tracker(tmp_path, rail_calibration=rail_file(tmp_path, renderer))
    tracker = Tracker(ros_client)
    try:
        tracker.connect()
        unknown = image_message(film.frame(0), 'mono8')
        unknown.encoding = 'bayer_rggb8'
        status, _ = tracker.send_until(unknown, lambda s, v: 'unreadable' in s.message, 'an unreadable frame')
        assert level(status) == 1 and "image encoding 'bayer_rggb8' is not supported" in status.message
        good = film.frame(2)
        tracker.send([image_message(good, 'mono8')])
        status, values = tracker.send_until(image_message(film.frame(1), 'mono8'),
                                            lambda s, v: 'refused' in s.message, 'a refused stamp')
        assert 'is not after the previous frame' in status.message and int(values['frames_refused']) >= 1
        _, other = camera(MarkerLayout(dictionary='5X5_50'), start_time=2000.0)
        status, _ = tracker.send_until(image_message(other.frame(0), 'mono8'),
                                       lambda s, v: 'another dictionary' in s.message, 'the dictionary named')
        assert '5X5_50 (ids 0, 1)' in status.message and level(status) == 1
        assert len(tracker.tracking()) == 1, 'only the one good frame gave a position'
    finally:
        assert node.stop() == 0, node.output()


def test_frames_wait_for_camera_info(tmp_path, ros_client):
    renderer, film = camera()
    node = start_tracker(tmp_path, rail_calibration=rail_file(tmp_path, renderer), use_camera_info=True)
    tracker = Tracker(ros_client)
    info = ros_client.publisher(CameraInfo, '/camera_info', IMAGE_QOS)
    try:
        tracker.connect()
        status, _ = tracker.status(lambda s, v: 'waiting for camera_info' in s.message, 'waiting')
        ros_client.wait_for_subscribers(info, timeout=30)
        info.publish(CameraInfo(width=WIDTH, height=HEIGHT, distortion_model='plumb_bob'))  # uncalibrated
        _, values = tracker.status(lambda s, v: v['lens'].startswith('none (camera_info'), 'the lens')
        tracker.send([image_message(film.frame(k), 'mono8') for k in (1, 2)])
        wait_for(lambda: len(tracker.tracking()) == 2, 10, what='positions after camera_info')
    finally:
        assert node.stop() == 0, node.output()


def write_video(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*'FFV1'), FPS, (WIDTH, HEIGHT), isColor=False)
    for frame in frames:
        writer.write(frame.image)
    writer.release()


def test_a_video_file_plays_at_its_frame_times_and_a_damaged_one_is_an_error(tmp_path, ros_client):
    renderer, film = camera(start_time=0.0)
    frames = list(film.frames(60))
    video = tmp_path / 'run.avi'
    write_video(video, frames)
    tracker = Tracker(ros_client)
    node = start_tracker(tmp_path, source=str(video), rail_calibration=rail_file(tmp_path, renderer))
    try:
        status, _ = tracker.status(lambda s, v: 'ended after 60 frames' in s.message, 'the end of the video')
        assert level(status) == 0
        received = tracker.tracking()
        assert len(received) == 60 - 6
        stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in received])
        visible = np.array([f.stamp_ns for f in frames if f.core_visible])
        np.testing.assert_allclose(stamps - stamps[0], visible - visible[0], atol=1_000)  # the file's times
        assert abs(stamps[0] * 1e-9 - time.time()) < 60, 'after the time the node started playing it'
    finally:
        assert node.stop() == 0, node.output()
    cut = tmp_path / 'cut.avi'
    cut.write_bytes(video.read_bytes()[:video.stat().st_size * 6 // 10])
    node = start_tracker(tmp_path, source=str(cut), rail_calibration=rail_file(tmp_path, renderer))
    try:
        status, _ = tracker.status(lambda s, v: 'truncated' in s.message, 'the truncation reported')
        assert level(status) == 2
    finally:
        assert node.stop() == 0, node.output()


@pytest.mark.parametrize('source, message', [('/no/such/run.mp4', 'video /no/such/run.mp4: no such file'),
                                             ('/dev/video97', 'camera /dev/video97: cannot open it')])
def test_a_source_that_cannot_be_opened_stops_the_node_saying_why(tmp_path, source, message):
    node = start_tracker(tmp_path, source=source)
    assert node.wait(timeout=60) == 1
    assert message in node.output()
