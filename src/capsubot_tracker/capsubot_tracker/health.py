"""The tracker's counters and the detection-rate check, over a window of frame stamps.

Rate rule (`RateRequirement`): the controller measures the housing's
average velocity over whole PWM periods (capsubot_controller.closed_loop.
VelocityEstimator: mean position over one period minus the mean N periods
before). With n positions per period the period means alias the motion
inside the period: on the exact model at T = 30 ms the estimate is off by
up to 0.5 % at n = 2.1, 0.26 % at 3.6, 0.12 % at 4.8 and 0.06 % at 7.2
(none when n is a whole number, which a real camera does not hold;
test_tracker_health.py). So the positions per second the node can publish
(frames with both markers found) must be at least
samples_per_period / shortest_period: 4 / 0.030 s = 133 Hz by default, the
shortest of the 30-200 ms periods the controller uses, which keeps that
error under 0.3 %, a tenth of the controller's 3 % goal. Frames lost in
bursts cost more: the estimator drops a period with a gap of more than 2.5
sample intervals and moves its window back.

All rates come from the frames' stamps, never from the wall clock, so the
same frames give the same counters on any machine; only the latency (time
the caller spent on a frame, s) is measured.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

DEFAULT_SHORTEST_PERIOD = 0.030   # s
DEFAULT_SAMPLES_PER_PERIOD = 4.0
DEFAULT_HEALTH_WINDOW = 1.0       # s of frame stamps
#: A stamp interval this many times the typical one means frames were dropped in between.
DROP_FACTOR = 1.5


@dataclasses.dataclass(frozen=True)
class RateRequirement:
    """Positions per second the velocity estimate needs (module docstring)."""

    shortest_period: float = DEFAULT_SHORTEST_PERIOD
    samples_per_period: float = DEFAULT_SAMPLES_PER_PERIOD

    def __post_init__(self) -> None:
        if not (math.isfinite(self.shortest_period) and 0.001 <= self.shortest_period <= 10.0):
            raise ValueError(f'shortest_period must be in [0.001, 10] s, got {self.shortest_period!r}')
        if not (math.isfinite(self.samples_per_period) and 2.0 <= self.samples_per_period <= 1000.0):
            raise ValueError(f'samples_per_period must be in [2, 1000], got {self.samples_per_period!r}')

    @property
    def minimum_rate(self) -> float:
        """Positions per second needed (Hz)."""
        return self.samples_per_period / self.shortest_period


@dataclasses.dataclass(frozen=True)
class TrackerStatistics:
    """Counters since the start, and rates and latency over the last window of stamps.

    frames: frames given; rejected_frames: of them, refused (stamp not after
    the previous one, or a frame of another size); dropped_frames: frames
    missing between stamps (estimated from the typical interval).
    housing_found, core_found, both_found: frames that gave a position of that
    marker, of both (a marker seen before the rail axis is known gives none).
    frame_rate, tracking_rate: frames and frames with both positions per
    second (Hz); housing_fraction, core_fraction: fraction of frames with a
    position of that marker; latency_p50, latency_p99, latency_max (s).
    metres_per_pixel: the scale in use (m/px). minimum_rate: the requirement (Hz).
    rate_ok: tracking_rate >= minimum_rate; None before the window has two frames.
    """

    frames: int
    rejected_frames: int
    dropped_frames: int
    housing_found: int
    core_found: int
    both_found: int
    frame_rate: float | None
    tracking_rate: float | None
    housing_fraction: float | None
    core_fraction: float | None
    latency_p50: float | None
    latency_p99: float | None
    latency_max: float | None
    metres_per_pixel: float | None
    minimum_rate: float
    rate_ok: bool | None

    def rate_message(self) -> str:
        """One line for the diagnostics: the rates and whether they suffice."""
        if (self.rate_ok is None or self.tracking_rate is None or self.frame_rate is None
                or self.housing_fraction is None or self.core_fraction is None):
            return 'not enough frames yet for a rate'
        text = (f'{self.tracking_rate:.1f} positions/s of {self.frame_rate:.1f} frames/s '
                f'(housing found in {100 * self.housing_fraction:.1f} %, core in {100 * self.core_fraction:.1f} %)')
        if self.rate_ok:
            return text
        return (f'{text}: below the {self.minimum_rate:.0f} /s that a velocity estimate over whole PWM '
                'periods needs')


class TrackerHealth:
    """Counts frames and keeps the last `window` seconds of stamps, detections and latencies."""

    def __init__(self, requirement: RateRequirement | None = None, window: float = DEFAULT_HEALTH_WINDOW):
        if not (math.isfinite(window) and 0.05 <= window <= 3600.0):
            raise ValueError(f'health window must be in [0.05, 3600] s, got {window!r}')
        self.requirement = requirement or RateRequirement()
        self.window_ns = round(window * 1e9)
        self.frames = self.rejected_frames = self.dropped_frames = 0
        self.housing_found = self.core_found = self.both_found = 0
        self.metres_per_pixel: float | None = None
        self._recent: collections.deque[tuple[int, bool, bool, float]] = collections.deque()
        self._intervals: collections.deque[int] = collections.deque(maxlen=64)

    def restart(self) -> None:
        """Forget the recent stamps (a new stream); the counters go on."""
        self._recent.clear()
        self._intervals.clear()

    def rejected(self) -> None:
        """A frame that was refused (no detection)."""
        self.frames += 1
        self.rejected_frames += 1

    def accepted(self, stamp_ns: int, housing: bool, core: bool, latency: float,
                 metres_per_pixel: float | None) -> None:
        """A processed frame: its stamp, which markers were found, the latency (s)."""
        self.frames += 1
        self.housing_found += housing
        self.core_found += core
        self.both_found += housing and core
        if metres_per_pixel is not None:
            self.metres_per_pixel = metres_per_pixel
        if self._recent:
            interval = stamp_ns - self._recent[-1][0]
            if len(self._intervals) >= 8:
                typical = float(np.median(self._intervals))
                if interval > DROP_FACTOR * typical:
                    self.dropped_frames += max(0, round(interval / typical) - 1)
            self._intervals.append(interval)
        self._recent.append((stamp_ns, housing, core, latency))
        while self._recent and self._recent[0][0] <= stamp_ns - self.window_ns:
            self._recent.popleft()

    def statistics(self) -> TrackerStatistics:
        recent = self._recent
        frame_rate = tracking_rate = housing_fraction = core_fraction = None
        latencies = np.array([entry[3] for entry in recent])
        rate_ok = None
        if len(recent) >= 2:
            typical = float(np.median(self._intervals)) if self._intervals else 0.0
            span = min(self.window_ns, recent[-1][0] - recent[0][0] + typical) * 1e-9
            frame_rate = len(recent) / span
            tracking_rate = sum(1 for entry in recent if entry[1] and entry[2]) / span
            housing_fraction = sum(entry[1] for entry in recent) / len(recent)
            core_fraction = sum(entry[2] for entry in recent) / len(recent)
            rate_ok = tracking_rate >= self.requirement.minimum_rate
        return TrackerStatistics(
            frames=self.frames, rejected_frames=self.rejected_frames, dropped_frames=self.dropped_frames,
            housing_found=self.housing_found, core_found=self.core_found, both_found=self.both_found,
            frame_rate=frame_rate, tracking_rate=tracking_rate,
            housing_fraction=housing_fraction, core_fraction=core_fraction,
            latency_p50=float(np.percentile(latencies, 50)) if latencies.size else None,
            latency_p99=float(np.percentile(latencies, 99)) if latencies.size else None,
            latency_max=float(latencies.max()) if latencies.size else None,
            metres_per_pixel=self.metres_per_pixel, minimum_rate=self.requirement.minimum_rate,
            rate_ok=rate_ok)
