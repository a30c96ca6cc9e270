"""Replay timing apart from ROS: when each recorded message is due, at a rate, with pauses (no rclpy).

Bag time is the messages' log time (ns). `PlaybackClock` maps it onto a wall
clock (monotonic seconds) so that recorded intervals are divided by `rate`;
pausing freezes bag time and resuming continues from where it stopped.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Iterator

from . import rosbag2


class PlaybackClock:
    """Bag time <-> wall time at a rate factor, with pause and resume; thread-safe."""

    def __init__(self, rate: float = 1.0, clock: Callable[[], float] = time.monotonic):
        if not rate > 0.0:
            raise ValueError(f'rate {rate} must be > 0 (1 = as recorded)')
        self.rate = float(rate)
        self._clock = clock
        self._lock = threading.Lock()
        self._bag_anchor = 0
        self._wall_anchor = clock()
        self._paused_at: int | None = None
        self._changed = threading.Condition(self._lock)

    def start(self, bag_time: int) -> None:
        """Let bag time `bag_time` (ns) be now; a paused clock stays paused, at `bag_time`."""
        with self._lock:
            self._bag_anchor = int(bag_time)
            self._wall_anchor = self._clock()
            if self._paused_at is not None:
                self._paused_at = int(bag_time)
            self._changed.notify_all()

    def now(self) -> int:
        """Current bag time (ns)."""
        with self._lock:
            return self._now_locked()

    def _now_locked(self) -> int:
        if self._paused_at is not None:
            return self._paused_at
        return self._bag_anchor + int((self._clock() - self._wall_anchor) * self.rate * 1e9)

    @property
    def paused(self) -> bool:
        with self._lock:
            return self._paused_at is not None

    def pause(self) -> bool:
        """Freeze bag time; False if already paused."""
        with self._lock:
            if self._paused_at is not None:
                return False
            self._paused_at = self._now_locked()
            self._changed.notify_all()
            return True

    def resume(self) -> bool:
        """Continue from the paused bag time; False if not paused."""
        with self._lock:
            if self._paused_at is None:
                return False
            self._bag_anchor = self._paused_at
            self._wall_anchor = self._clock()
            self._paused_at = None
            self._changed.notify_all()
            return True

    def wait_until(self, bag_time: int, stop: threading.Event, max_wait_s: float = 0.05) -> bool:
        """Block until bag time reaches `bag_time` (ns); False if `stop` was set first."""
        while not stop.is_set():
            with self._lock:
                if self._paused_at is not None:
                    self._changed.wait(max_wait_s)
                    continue
                remaining_s = (bag_time - self._now_locked()) / (self.rate * 1e9)
                if remaining_s <= 0.0:
                    return True
            stop.wait(min(remaining_s, max_wait_s))
        return False


def start_time(path, topics: Iterable[str] | None = None) -> int | None:
    """Log time (ns) of the first message of a bag (of `topics` if given), None if empty."""
    for message in rosbag2.read_messages(path, topics):
        return message.log_time
    return None


def replay_messages(path, topics: Iterable[str] | None, start_offset_s: float = 0.0
                    ) -> tuple[int | None, Iterator[rosbag2.BagMessage]]:
    """(bag time replay starts at, the messages of `topics` from it on).

    The start is `start_offset_s` after the bag's first message (of any topic), as
    `ros2 bag play --start-offset` counts it.
    """
    if not start_offset_s >= 0.0:
        raise ValueError(f'start_offset {start_offset_s} must be >= 0 s')
    topic_list = list(topics) if topics is not None else None
    first = start_time(path)
    if first is None:
        return None, iter(())
    begin = first + int(round(start_offset_s * 1e9))
    return begin, rosbag2.read_messages(path, topic_list, start_time=begin)
