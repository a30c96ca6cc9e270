"""`camera_sim_node`: a camera filming the simulated robot, for tests and demos without hardware.

Subscribes to the simulator's capsubot/state (CapsuleState: housing position x and core
offset xi) and publishes `image_raw` (sensor_msgs/Image, the `camera` QoS a camera driver
offers) at `fps` of the states' clock: the housing marker drawn at x +
housing_marker_offset, the core marker at x + xi + core_marker_offset, each frame rendered
over its exposure (motion blur) with sensor noise, a lighting step and an occlusion as
the parameters say, and stamped at the middle of its exposure. So sim_node -> camera_sim_node
-> tracker_node -> controller_node runs the camera path without a camera
(`capsubot up --sim-time --camera-sim`); the simulator's own capsubot/tracking is then
remapped to capsubot/sim_tracking, the truth beside the measurement.

Frames are rendered as soon as the states cover their exposure; frames in a gap of the
state stream are skipped and counted (capsubot_tracker.camera_sim, no rclpy). The state
callback only queues each state and a thread of its own renders and publishes: a camera that
renders more slowly than the simulator runs falls behind (its frames keep their stamps)
instead of losing states from the subscription's history. This node declares the parameters
and wires the two topics; capsubot_common.node_main runs it.
"""
from __future__ import annotations

import array
import queue
import threading

from builtin_interfaces.msg import Time
from rclpy.node import Node
from sensor_msgs.msg import Image

from capsubot_common import ros_topics, topics
from capsubot_common.node_main import run_node
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change, read_at_start
from capsubot_common.signals import StopFlag
from capsubot_tracker.camera_sim_parameters import NODE_NAME, PARAMETERS, camera_simulation
from capsubot_tracker.image_encodings import gray_to_image

NS_PER_S = 1_000_000_000


class CameraSimNode(Node):
    """capsubot/state in, rendered image_raw out (see the module docstring)."""

    def __init__(self, argv: list[str], stop_requested: StopFlag):
        super().__init__(NODE_NAME)
        values = declare_parameters(self, PARAMETERS, argv=argv)
        on_parameter_change(self, PARAMETERS, read_at_start(PARAMETERS, 'restart the node to change it'))
        self._simulation = camera_simulation(values)
        self._encoding = values['encoding']
        self._frame_id = values['frame_id']
        self._stop_requested = stop_requested
        self._states: queue.SimpleQueue = queue.SimpleQueue()
        self._image_pub = ros_topics.publisher(self, topics.IMAGE_RAW)
        ros_topics.subscription(self, topics.STATE, self._on_state)
        view = self._simulation.renderer.view
        self.get_logger().info(
            f'filming capsubot/state: {view.width}x{view.height} px {self._encoding} at '
            f'{self._simulation.camera.fps:g} fps, {view.metres_per_pixel * 1e3:g} mm/px, exposure '
            f'{self._simulation.camera.exposure * 1e3:g} ms')
        self._renderer = threading.Thread(target=self._render, name='render', daemon=True)
        self._renderer.start()

    def _on_state(self, message) -> None:
        self._states.put((message.header.stamp.sec * NS_PER_S + message.header.stamp.nanosec,
                          message.x, message.xi))

    def _render(self) -> None:
        """The render thread: each queued state, the frames it completes, published."""
        skipped_reported = 0
        while not self._stop_requested.is_set():
            try:
                time_ns, x, xi = self._states.get(timeout=0.1)
            except queue.Empty:
                continue
            for frame in self._simulation.add_state(time_ns, x, xi):
                data, step = gray_to_image(frame.image, self._encoding)
                image = Image(height=frame.image.shape[0], width=frame.image.shape[1],
                              encoding=self._encoding, is_bigendian=0, step=step,
                              data=array.array('B', data))
                sec, nanosec = divmod(frame.stamp_ns, NS_PER_S)
                image.header.stamp = Time(sec=sec, nanosec=nanosec)
                image.header.frame_id = self._frame_id
                if not self.context.ok():
                    return
                self._image_pub.publish(image)
            if self._simulation.skipped > skipped_reported:
                self.get_logger().warning(
                    f'{self._simulation.skipped - skipped_reported} frames skipped: a gap in '
                    f'capsubot/state up to {time_ns / NS_PER_S:.6f} s')
                skipped_reported = self._simulation.skipped

    def close(self) -> None:
        """Stop the render thread (the stop flag is set)."""
        self._renderer.join(timeout=2.0)


def _finish(node: CameraSimNode, code: int) -> int:
    node.close()
    return code


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP (run_node)."""
    return run_node(NODE_NAME, lambda start: CameraSimNode(start.argv, start.stop), args=args,
                    summary=__doc__, parameters=PARAMETERS, finish=_finish)


if __name__ == '__main__':
    raise SystemExit(main())
