"""QoS towards the publishers: the recorder's subscription that every offered profile serves, the
replay publisher's, and what makes an offer and a request incompatible (no rclpy)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence

from .. import rosbag2

SUBSCRIPTION_DEPTH = 10_000
"""History depth of the recorder's subscriptions: what DDS holds for it while its Python thread
does not run (10 s of the 1 kHz state; DDS allocates memory only for messages that wait).
Measured: under CPU overload a recorder's thread went 2-4 s without taking, which a depth of
1000 turned into lost messages (bench/bench_recorder.py, README)."""
PLAYBACK_DEFAULT_DEPTH = 10
"""Depth of a replay publisher when the recording does not know the publishers' depth."""


def incompatibility(offered: Mapping, requested: Mapping) -> str:
    """'' if a publisher offering `offered` serves a subscription with `requested` QoS, else the
    offered policies that it cannot serve (e.g. 'best_effort')."""
    problems = []
    if requested.get('reliability') == 'reliable' and offered.get('reliability') == 'best_effort':
        problems.append('best_effort')
    if requested.get('durability') == 'transient_local' and offered.get('durability') == 'volatile':
        problems.append('volatile')
    return ' and '.join(problems)


def subscription_qos(offered: Sequence[Mapping]) -> dict:
    """QoS that every offered profile serves: best effort if any publisher is best effort,
    transient local only if all are (so late-joining gets latched messages), keep last."""
    reliability = ('best_effort' if any(p.get('reliability') == 'best_effort' for p in offered)
                   else 'reliable')
    durability = ('transient_local' if offered and all(p.get('durability') == 'transient_local'
                                                       for p in offered) else 'volatile')
    return rosbag2.qos_profile(depth=SUBSCRIPTION_DEPTH, reliability=reliability,
                               durability=durability)


def playback_qos(offered: Sequence[Mapping]) -> dict:
    """QoS to replay a topic with: best effort only if all recorded publishers were,
    transient local if all were, the largest recorded depth (10 when unknown)."""
    reliability = ('best_effort' if offered and all(p.get('reliability') == 'best_effort'
                                                    for p in offered) else 'reliable')
    durability = ('transient_local' if offered and all(p.get('durability') == 'transient_local'
                                                       for p in offered) else 'volatile')
    depths = [int(p.get('depth', 0)) for p in offered
              if p.get('history') in ('keep_last', 'keep_all') and int(p.get('depth', 0)) > 0]
    return rosbag2.qos_profile(depth=max(depths, default=PLAYBACK_DEFAULT_DEPTH),
                               reliability=reliability, durability=durability)
