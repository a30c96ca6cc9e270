"""rclpy side of the bag nodes: message classes by name, QoS profiles to and from rosbag2's form."""
from __future__ import annotations

from collections.abc import Mapping

from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from capsubot_common import ros_topics

from . import rosbag2, schemas

_POLICIES = {
    'history': HistoryPolicy,
    'reliability': ReliabilityPolicy,
    'durability': DurabilityPolicy,
    'liveliness': LivelinessPolicy,
}


def message_class(type_name: str):
    """The generated Python class of 'pkg/msg/Type'; ImportError/AttributeError if not installed."""
    schemas.split_type_name(type_name)  # ValueError naming what is wrong with the name
    return ros_topics.message_class(type_name)


def _policy_name(policy: str, value) -> str:
    try:
        return _POLICIES[policy](int(value)).name.lower()
    except ValueError:
        return 'unknown'


def qos_to_dict(profile: QoSProfile) -> dict:
    """A discovered endpoint's QoS as rosbag2 stores it (history of remote endpoints is 'unknown')."""
    return rosbag2.qos_profile(
        history=_policy_name('history', profile.history),
        depth=profile.depth,
        reliability=_policy_name('reliability', profile.reliability),
        durability=_policy_name('durability', profile.durability),
        deadline=rosbag2.duration_dict(profile.deadline.nanoseconds),
        lifespan=rosbag2.duration_dict(profile.lifespan.nanoseconds),
        liveliness=_policy_name('liveliness', profile.liveliness),
        liveliness_lease_duration=rosbag2.duration_dict(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def qos_from_dict(profile: Mapping) -> QoSProfile:
    """A QoSProfile with the history, depth, reliability and durability of a rosbag2 profile."""
    return ros_topics.ros_qos(profile.get('reliability', 'reliable'),
                              profile.get('durability', 'volatile'), profile.get('depth', 10),
                              profile.get('history', 'keep_last'))


def type_hash_text(endpoint_hash) -> str:
    """'RIHS01_<hex>' of an rclpy TypeHash, '' when the endpoint did not send one."""
    if endpoint_hash is None or getattr(endpoint_hash, 'version', 0) < 1:
        return ''
    return str(endpoint_hash)
