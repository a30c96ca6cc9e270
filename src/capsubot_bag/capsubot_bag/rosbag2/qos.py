"""QoS profiles in rosbag2's form (metadata version 9: policy names, durations as {sec, nsec})."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from .errors import BagError
from .metadata import dump_yaml

INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
"""RMW_DURATION_INFINITE as rosbag2 writes it."""

QOS_NAMES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                   'best_available'),
}
"""Allowed names of the QoS policies, index = the rmw enum value (metadata versions 4..8 store numbers)."""


def duration_dict(nanoseconds: int) -> dict:
    """{'sec', 'nsec'} of a duration in ns (rmw_time_t)."""
    return {'sec': int(nanoseconds) // 1_000_000_000, 'nsec': int(nanoseconds) % 1_000_000_000}


def qos_profile(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
                durability: str = 'volatile', deadline: Mapping | None = None,
                lifespan: Mapping | None = None, liveliness: str = 'automatic',
                liveliness_lease_duration: Mapping | None = None,
                avoid_ros_namespace_conventions: bool = False) -> dict:
    """One QoS profile as rosbag2 (metadata version 9) stores it; durations default to infinite."""
    profile: dict[str, Any] = {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability,
        'deadline': dict(deadline or INFINITE_DURATION),
        'lifespan': dict(lifespan or INFINITE_DURATION),
        'liveliness': liveliness,
        'liveliness_lease_duration': dict(liveliness_lease_duration or INFINITE_DURATION),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }
    for policy, names in QOS_NAMES.items():
        if profile[policy] not in names:
            raise ValueError(f'QoS {policy} {profile[policy]!r} is not one of {names}')
    if profile['depth'] < 0:
        raise ValueError(f'QoS depth {depth} must be >= 0')
    return profile


def dump_qos_profiles(profiles: Sequence[Mapping]) -> str:
    """The YAML text of a list of profiles, as in the MCAP channel metadata `offered_qos_profiles`."""
    if not profiles:
        return '[]'
    return dump_yaml([dict(p) for p in profiles]).rstrip('\n')


def parse_qos_profiles(value: str | Sequence[Mapping] | None) -> list[dict]:
    """Profiles from YAML text or a parsed list; numbers (metadata v4..8) become names."""
    if not value:
        return []
    items = yaml.safe_load(value) if isinstance(value, str) else value
    if not isinstance(items, list):
        raise BagError(f'offered_qos_profiles is not a list: {value!r}')
    profiles = []
    for item in items:
        profile = dict(item)
        for policy, names in QOS_NAMES.items():
            raw = profile.get(policy, 'unknown')
            if isinstance(raw, int):
                profile[policy] = names[raw] if 0 <= raw < len(names) else 'unknown'
            else:
                profile[policy] = str(raw).lower()
        profiles.append(profile)
    return profiles

