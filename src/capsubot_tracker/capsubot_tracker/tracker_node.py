"""`tracker_node`: the housing and core markers filmed on the rail, as capsubot/tracking in metres.

Frames come from `image_raw` (sensor_msgs/Image, what usb_cam, v4l2_camera and the other
ROS camera drivers publish, or camera_sim_node; encodings mono8, mono16, bgr8, rgb8, bgra8,
rgba8, yuv422/uyvy, yuv422_yuy2/yuyv, nv21, nv24), subscribed with the `camera` QoS
(best effort, keep last 5: the newest frames, never a queue of old ones), with the lens
from `camera_info` when use_camera_info is set; or, with `source`, from a camera device
(/dev/video0, through OpenCV) or a video file the node opens itself (played at its
frame rate once capsubot/tracking's subscribers are there: their number held for a second).

Each frame in which both markers are measured gives one capsubot/tracking (Tracking:
housing and core along the rail, m) stamped with the frame's exposure time: the image
header's stamp, a device frame's grab time, or a file frame's time in the file after the
moment the node started playing it. A frame with one marker or none gives no message:
a Tracking holds both positions, and a missing one is never sent as a zero, a NaN or the
last value. The positions go out with the `samples` QoS, as the simulator's do.

/diagnostics (status `capsubot_tracker: tracker`, hardware_id the node's name), every
diagnostics_period: frame and position rates, the fraction of frames each marker was found
in, dropped (gaps in the stamps), refused (stamp not after the previous one, another size)
and unreadable frames (unknown encoding), latency per frame, scale, axis, lens, and the
latest stamp processed. WARN when the positions per second fall below what the
controller's velocity estimate needs (samples_per_period in the shortest_period), when
frames are unreadable or refused, when no frame arrives, or when no marker is found (then
naming another dictionary whose markers are in view); ERROR when the source fails (a
truncated or corrupt video, a camera that stops).

The tracking itself is capsubot_tracker.tracker_session (no rclpy); this node declares the
parameters, wires the topics and the source thread; capsubot_common.node_main runs it.
"""
from __future__ import annotations

import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from capsubot_common import names, ros_topics, topics
from capsubot_common.node_main import run_node
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change, read_at_start
from capsubot_common.signals import StopFlag
from capsubot_msgs.msg import Tracking
from capsubot_tracker.calibration_files import camera_info_calibration
from capsubot_tracker.tracker_parameters import NODE_NAME, PARAMETERS, source_kind, tracker_config
from capsubot_tracker.tracker_session import ERROR, OK, TrackingSession
from capsubot_tracker.video import VideoError, VideoSource

DIAGNOSTIC_NAME = 'capsubot_tracker: tracker'
NS_PER_S = 1_000_000_000
#: s the number of capsubot/tracking's subscribers must hold before a video file plays.
FILE_DISCOVERY_S = 1.0
_LEVELS = {OK: DiagnosticStatus.OK, ERROR: DiagnosticStatus.ERROR}


def _time_msg(stamp_ns: int) -> Time:
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


class TrackerNode(Node):
    """Parameters, the frame source, capsubot/tracking and /diagnostics around a TrackingSession."""

    def __init__(self, argv: list[str], stop_requested: StopFlag):
        super().__init__(NODE_NAME)
        values = declare_parameters(self, PARAMETERS, argv=argv)
        on_parameter_change(self, PARAMETERS, read_at_start(PARAMETERS, 'restart the node to change it'))
        kind = source_kind(values['source'])
        if values['use_camera_info'] and kind != 'topic':
            raise ValueError('parameter use_camera_info: camera_info comes beside image_raw; with '
                             f"source {values['source']!r} give the lens as camera_info_file")
        config = tracker_config(values)
        self._stop_requested = stop_requested
        self._frame_id = values['frame_id']
        self._play_after = tuple(names.qualify(node, self.get_namespace())
                                 for node in values['play_after_subscribers'])
        self._lock = threading.Lock()
        self._last_level = ''
        self._tracking_pub = ros_topics.publisher(self, topics.TRACKING)
        self._diagnostics_pub = ros_topics.publisher(self, topics.DIAGNOSTICS_TOPIC)
        self._video: VideoSource | None = None
        self._reader: threading.Thread | None = None
        if kind == 'topic':
            source = self.resolve_topic_name(names.IMAGE_RAW)
            self._session = TrackingSession(config, source, wait_for_camera_info=values['use_camera_info'])
            ros_topics.subscription(self, topics.IMAGE_RAW, self._on_image)
            if values['use_camera_info']:
                ros_topics.subscription(self, topics.CAMERA_INFO, self._on_camera_info)
        else:
            self._video = VideoSource(values['source'], fps=values['fps'] or None,
                                      clock=lambda: self.get_clock().now().nanoseconds)
            self._session = TrackingSession(config, values['source'])
            self._reader = threading.Thread(target=self._read_source, name='frames', daemon=True)
        self.create_timer(values['diagnostics_period'], self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        scale = 'a rail calibration' if config.rail_calibration else "the markers' printed side"
        self.get_logger().info(
            f'tracking markers {config.layout.housing_id} (housing) and {config.layout.core_id} '
            f'(core) of {config.layout.dictionary} from {self._session.source}, scale from {scale}, '
            f'lens {self._session.lens}{" (waiting for camera_info)" if values["use_camera_info"] else ""}')
        if self._reader is not None:
            self._reader.start()

    # --- frames ----------------------------------------------------------
    def _on_image(self, message) -> None:
        stamp_ns = message.header.stamp.sec * NS_PER_S + message.header.stamp.nanosec
        with self._lock:
            result = self._session.message_frame(
                message.data, message.encoding, message.width, message.height, message.step,
                bool(message.is_bigendian), stamp_ns, time.monotonic_ns())
        self._publish(result)

    def _on_camera_info(self, message) -> None:
        try:
            calibration, problem = camera_info_calibration(
                message.width, message.height, message.k, message.d, message.distortion_model), ''
        except ValueError as error:
            calibration, problem = None, str(error)
        with self._lock:
            waiting = self._session.waiting_for_camera_info
            self._session.camera_info(calibration, problem)
            lens = self._session.lens
        if waiting:
            self.get_logger().info(f'camera_info received: lens {lens}' + (f' ({problem})' if problem else ''))

    def _read_source(self) -> None:
        """The source thread: a device's or a file's frames; a file's paced at its frame times
        once capsubot/tracking's subscribers are there."""
        assert self._video is not None
        video = self._video
        if not video.is_device and not self._wait_for_subscribers():
            return
        started_ros_ns = self.get_clock().now().nanoseconds
        started_ns = time.monotonic_ns()
        try:
            for frame in video.frames():
                if self._stop_requested.is_set() or not self.context.ok():
                    return
                stamp_ns = frame.stamp_ns
                if not video.is_device:
                    wait_s = (started_ns + frame.stamp_ns - time.monotonic_ns()) * 1e-9
                    if wait_s > 0.0 and self._stop_requested.wait(wait_s):
                        return
                    stamp_ns = started_ros_ns + frame.stamp_ns
                with self._lock:
                    result = self._session.frame(frame.gray, stamp_ns, time.monotonic_ns())
                self._publish(result)
        except VideoError as error:
            with self._lock:
                self._session.fail_source(str(error))
            self.get_logger().error(str(error))
            return
        problems = video.report.problems()
        if video.is_device:
            problems = [f'camera {video.name} stopped delivering frames after {video.report.frames_read} '
                        '(unplugged, or taken by another program?)']
        with self._lock:
            self._session.end_of_source(problems, video.report.frames_read)
            status = self._session.source_problem or self._session.source_ended
        if problems:
            self.get_logger().error(status)
        else:
            self.get_logger().info(status)

    def _wait_for_subscribers(self) -> bool:
        """Until the nodes of play_after_subscribers subscribe to capsubot/tracking and every
        subscription the graph shows is matched; without such nodes, until capsubot/tracking
        has subscribers and their number held for FILE_DISCOVERY_S (each subscriber matches on
        its own: one found first is no sign the others are). False when asked to stop."""
        count, since = 0, time.monotonic()
        topic = self._tracking_pub.topic_name
        while not self._stop_requested.wait(0.05):
            now_count = self._tracking_pub.get_subscription_count()
            if self._play_after:
                on_graph = self.get_subscriptions_info_by_topic(topic)
                subscribers = {names.qualify(info.node_name, info.node_namespace) for info in on_graph}
                if set(self._play_after) <= subscribers and now_count >= len(on_graph):
                    return True
                continue
            if now_count != count:
                count, since = now_count, time.monotonic()
            elif count and time.monotonic() - since >= FILE_DISCOVERY_S:
                return True
        return False

    def _publish(self, result) -> None:
        if not TrackingSession.publishable(result):
            return
        message = Tracking(housing=result.housing, core=result.core)
        message.header.stamp = _time_msg(result.stamp_ns)
        message.header.frame_id = self._frame_id
        self._tracking_pub.publish(message)
        with self._lock:
            self._session.published += 1

    # --- status ----------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            status = self._session.status(time.monotonic_ns())
        array = DiagnosticArray(status=[DiagnosticStatus(
            level=_LEVELS.get(status.level, DiagnosticStatus.WARN), name=DIAGNOSTIC_NAME,
            message=status.message, hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=key, value=value) for key, value in status.values.items()])])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)
        if status.level != self._last_level:  # rclpy wants one severity per call site
            if status.level == OK:
                self.get_logger().info(status.message)
            elif status.level == ERROR:
                self.get_logger().error(status.message)
            else:
                self.get_logger().warning(status.message)
            self._last_level = status.level

    def close(self) -> None:
        """Stop the source thread and release the device or file."""
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self._video is not None and (self._reader is None or not self._reader.is_alive()):
            self._video.close()


def _finish(node: TrackerNode, code: int) -> int:
    node.close()
    return code


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP (run_node)."""
    return run_node(NODE_NAME, lambda start: TrackerNode(start.argv, start.stop), args=args,
                    summary=__doc__, parameters=PARAMETERS, finish=_finish,
                    start_errors=(VideoError,))


if __name__ == '__main__':
    raise SystemExit(main())
