"""An rclpy node in the test process, spun in a background thread.

Tests use it to publish inputs and collect what the nodes under test publish,
over real DDS between processes.
"""
from __future__ import annotations

import threading
import time
from collections import defaultdict

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile


class TestClient:
    """Owns an rclpy context, one node and an executor thread."""

    __test__ = False  # a helper whose name starts with Test, not a test class

    def __init__(self, name: str = 'test_client'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.received: dict[str, list] = defaultdict(list)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down while spinning
                if self.context.ok():
                    raise
                return

    def collect(self, msg_type, topic: str, qos: QoSProfile | int = 10):
        """Subscribe and keep every (receive time, message) in `received[topic]`."""
        def callback(msg):
            with self.lock:
                self.received[topic].append((time.monotonic(), msg))
        return self.node.create_subscription(msg_type, topic, callback, qos)

    def collect_serialized(self, msg_type, topic: str, qos: QoSProfile | int = 10) -> list[tuple[float, bytes]]:
        """Subscribe without decoding (the cheapest way to keep up with 1 kHz or a burst);
        returns the list it fills with (wall-clock receive time in s, serialized message)."""
        received: list[tuple[float, bytes]] = []
        self.node.create_subscription(msg_type, topic, lambda data: received.append((time.time(), data)),
                                      qos, raw=True)
        return received

    def messages(self, topic: str) -> list:
        with self.lock:
            return [m for _, m in self.received[topic]]

    def publisher(self, msg_type, topic: str, qos: QoSProfile | int = 10):
        return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while publisher.get_subscription_count() < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f'no subscriber on {publisher.topic_name} after {timeout} s')
            time.sleep(0.02)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._thread.join(timeout=2.0)

    def __enter__(self) -> TestClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
