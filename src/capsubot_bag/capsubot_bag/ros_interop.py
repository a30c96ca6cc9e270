"""rclpy side of the bag nodes: message classes by name, QoS profiles to and from rosbag2's form."""
from __future__ import annotations

import importlib
import signal
from typing import Callable, Mapping

from capsubot_common.signals import STOP_SIGNALS, StopFlag, ignore_stop_signals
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


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP end spinning, and only that, for as long as the `with` block lasts.

    The first signal sets `requested`; later ones (a second Ctrl-C, a launcher's own SIGINT
    after the terminal's, SIGTERM after SIGINT) are counted and `on_repeat` is called, but
    nothing is interrupted: files are closed whole. At the end of the block the signals are
    ignored (the process is about to exit: CPython would reset them to their default action
    while finalizing, and a launcher's late SIGINT would kill a process that closed cleanly).
    Enter it before rclpy.init (with SignalHandlerOptions.NO), so a signal during start-up is
    not a KeyboardInterrupt either.
    """

    SIGNALS = STOP_SIGNALS

    def __init__(self, on_repeat: Callable[[int], None] | None = None):
        self.requested = StopFlag()
        self.received: list[int] = []
        self._on_repeat = on_repeat

    def _handle(self, signum, _frame) -> None:
        self.received.append(signum)
        if self.requested.is_set():
            if self._on_repeat is not None:
                self._on_repeat(signum)
            return
        self.requested.set()

    def __enter__(self) -> 'StopSignals':
        for sig in self.SIGNALS:
            signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        ignore_stop_signals()


def spin_until_stopped(executor, context, stop: StopFlag,
                       done: Callable[[], bool] = lambda: False, period_s: float = 0.1) -> None:
    """Spin until `stop` is set (StopSignals.requested), the context shuts down or `done()` is true."""
    while not stop.is_set() and context.ok() and not done():
        executor.spin_once(timeout_sec=period_s)
