"""rclpy side of the bag nodes: message classes by name, QoS profiles to and from rosbag2's form."""
from __future__ import annotations

import importlib
import signal
import threading
from typing import Callable, Mapping

from rclpy.exceptions import ParameterUninitializedException
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from . import rosbag2, schemas

_POLICIES = {
    'history': HistoryPolicy,
    'reliability': ReliabilityPolicy,
    'durability': DurabilityPolicy,
    'liveliness': LivelinessPolicy,
}


def message_class(type_name: str):
    """The generated Python class of 'pkg/msg/Type'; ImportError/AttributeError if not installed."""
    package, namespace, name = schemas.split_type_name(type_name)
    module = importlib.import_module(f'{package}.{namespace}')
    return getattr(module, name)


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
    history = HistoryPolicy.KEEP_ALL if profile.get('history') == 'keep_all' else HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history,
        depth=max(1, int(profile.get('depth', 10))),
        reliability=(ReliabilityPolicy.BEST_EFFORT if profile.get('reliability') == 'best_effort'
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if profile.get('durability') == 'transient_local'
                    else DurabilityPolicy.VOLATILE))


def type_hash_text(endpoint_hash) -> str:
    """'RIHS01_<hex>' of an rclpy TypeHash, '' when the endpoint did not send one."""
    if endpoint_hash is None or getattr(endpoint_hash, 'version', 0) < 1:
        return ''
    return str(endpoint_hash)


def parameter_value(node, name: str, default):
    """A declared parameter's value; `default` for one declared by type and never set."""
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:
        return default


def spin_until_stopped(executor, context, done: Callable[[], bool] = lambda: False,
                       period_s: float = 0.1) -> None:
    """Spin until SIGINT or SIGTERM arrives, the context shuts down or `done()` is true.

    The signals are handled here (initialise rclpy with SignalHandlerOptions.NO), so
    the context is still valid afterwards: the node can close its files and log. The
    handlers stay installed on return, so a second Ctrl-C while the node closes its
    bag changes nothing (the default handler would interrupt the close).
    """
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.is_set() and context.ok() and not done():
        executor.spin_once(timeout_sec=period_s)
