"""A node that republishes what it receives, for round-trip tests.

Usage: python -m support.ros.echo_node pkg/msg/Type [pkg/msg/Type ...]
For every type it subscribes to /echo/in/<Type> and republishes each message
unchanged on /echo/out/<Type> (reliable, depth 50). Prints "ready" once set up.
"""
import importlib
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def message_class(type_name: str):
    """Import the class of 'pkg/msg/Type'."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def main() -> int:
    rclpy.init()
    node = Node('echo_node')
    keep = []
    for type_name in sys.argv[1:]:
        cls = message_class(type_name)
        name = type_name.split('/')[-1]
        publisher = node.create_publisher(cls, f'/echo/out/{name}', 50)
        keep.append(node.create_subscription(cls, f'/echo/in/{name}', publisher.publish, 50))
    print('ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
