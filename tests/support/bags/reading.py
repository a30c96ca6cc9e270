"""Read a recorded bag with `rosbags` (independent of the product's code).

Tests check recordings with this reader so a bug shared by the recorder and
the suite's own analysis cannot hide itself.
"""
from __future__ import annotations

import pathlib
from collections import defaultdict

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore


def read_bag(path: str | pathlib.Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time ns, decoded message)], types from the bag's own schemas."""
    messages: dict[str, list[tuple[int, object]]] = defaultdict(list)
    with AnyReader([pathlib.Path(path)],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, log_time, raw in reader.messages():
            messages[connection.topic].append(
                (log_time, reader.deserialize(raw, connection.msgtype)))
    return dict(messages)


def stamp_seconds(stamp) -> float:
    """builtin_interfaces/Time as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def commanded_stretches(messages, topic: str = '/capsubot/controller_status'
                        ) -> list[tuple[float, float, float]]:
    """(start s, end s, velocity m/s) of each run of equal commanded velocity in the
    controller's status, by its header stamp (when the controller took the command;
    a message's log time is when it reached the recorder, a DDS repair later under load)."""
    import math
    stretches = []
    for _, status in messages.get(topic, []):
        t, v = stamp_seconds(status.header.stamp), float(status.commanded_velocity)
        if not math.isfinite(v):
            continue
        if stretches and stretches[-1][2] == v:
            stretches[-1][1] = t
        else:
            if stretches:
                stretches[-1][1] = t
            stretches.append([t, t, v])
    return [tuple(s) for s in stretches]


def housing_velocity(messages, start: float, end: float,
                     topic: str = '/capsubot/tracking') -> float:
    """Average housing velocity (m/s) from tracking between two times (s): x_t / t."""
    import numpy as np
    points = [(stamp_seconds(m.header.stamp), m.housing) for _, m in messages[topic]]
    t = np.array([p[0] for p in points])
    x = np.array([p[1] for p in points])
    inside = (t >= start) & (t <= end)
    if inside.sum() < 10:
        raise AssertionError(f'only {inside.sum()} tracking samples in [{start:.2f}, {end:.2f}] s')
    slope, _ = np.polyfit(t[inside], x[inside], 1)
    return float(slope)
