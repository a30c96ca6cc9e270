"""rclpy side of the topics table (capsubot_common.topics): QoS profiles, message classes,
publishers and subscriptions.

Every publisher and subscription of the suite's nodes and tools is created here from its
`Topic` (name, message type and QoS from the table), so no node states a QoS of its own.
`ros_qos` is the one place a rclpy QoSProfile is built; the bag nodes use it for the
profiles a recording stored.
"""
from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import topics


def ros_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
            history: str = 'keep_last') -> QoSProfile:
    """A rclpy QoSProfile from the policies' names (as topics.QosProfile and rosbag2 write
    them; anything but 'best_effort', 'transient_local', 'keep_all' is the ROS default)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if history == 'keep_all' else HistoryPolicy.KEEP_LAST,
        depth=max(1, int(depth)),
        reliability=(ReliabilityPolicy.BEST_EFFORT if reliability == 'best_effort'
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local'
                    else DurabilityPolicy.VOLATILE))


def qos_profile(profile: topics.QosProfile) -> QoSProfile:
    """The rclpy QoSProfile of a named profile of the table."""
    return ros_qos(profile.reliability, profile.durability, profile.depth, profile.history)


def message_class(type_name: str):
    """The generated class of 'pkg/msg/Type'; ValueError for a malformed name,
    ImportError/AttributeError when it is not installed."""
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'{type_name!r} is not a message type name (package/msg/Type)')
    package, namespace, name = parts
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def publisher(node, topic: topics.Topic, name: str | None = None, **kwargs):
    """A publisher of `topic` (its type and publishers' QoS) on `node`; `name` replaces the
    table's name (a tool's --topic)."""
    return node.create_publisher(message_class(topic.type), name or topic.name,
                                 qos_profile(topic.qos), **kwargs)


def subscription(node, topic: topics.Topic, callback, name: str | None = None,
                 profile: topics.QosProfile | None = None, **kwargs):
    """A subscription to `topic` (its type and subscribers' QoS, or `profile`) on `node`."""
    return node.create_subscription(message_class(topic.type), name or topic.name, callback,
                                    qos_profile(profile or topic.subscription_qos), **kwargs)
