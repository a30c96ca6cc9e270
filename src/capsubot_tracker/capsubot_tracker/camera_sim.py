"""A simulated camera fed by the simulator's state: which frames are due, and their pixels (no rclpy).

    simulation = CameraSimulation(layout, view, fps=240.0, exposure=0.001)
    for frame in simulation.add_state(time_ns, x, xi):   # each capsubot/state sample, in order
        publish(frame.stamp_ns, frame.image)              # RenderedFrame: image and the truth

The markers sit at x + housing_offset (housing) and x + xi + core_offset (core) along the
rail. Frame k is exposed over k / fps +- exposure / 2 of the states' clock (simulated time
with the simulator's /clock) and rendered by rendering.SimulatedCamera (motion blur over the
exposure, noise, lighting step, occlusion) as soon as the states cover its exposure, the
positions interpolated linearly between state samples (1 ms apart by default, far closer
than the motion's time scales). A frame whose exposure meets a gap in the states longer
than MAX_STATE_GAP is skipped and counted, never drawn from an interpolation across the
gap. A state stamped before the last one starts the stream afresh (a new simulation).
"""
from __future__ import annotations

import collections
import math
from collections.abc import Collection

import numpy as np

from .detection import MarkerLayout
from .rendering import (
    DEFAULT_BLUR_SAMPLES,
    CameraView,
    LightingStep,
    MarkerRenderer,
    Occlusion,
    RenderedFrame,
    SimulatedCamera,
)

#: Longest interval between two states that frames are rendered across (s).
MAX_STATE_GAP = 0.010
#: States kept behind the latest one (s): more than an exposure and a frame interval.
STATE_HISTORY = 0.2


class CameraSimulation:
    """Frames of the markers at the positions capsubot/state gives (module docstring)."""

    def __init__(self, layout: MarkerLayout, view: CameraView, *, fps: float, exposure: float,
                 noise: float = 0.0, lighting: Collection[LightingStep] = (),
                 occlusions: Collection[Occlusion] = (), seed: int = 0,
                 blur_samples: int = DEFAULT_BLUR_SAMPLES, housing_offset: float = 0.0,
                 core_offset: float = 0.0):
        self.renderer = MarkerRenderer(layout, view)
        self.camera = SimulatedCamera(self.renderer, self._trajectory, fps=fps, exposure=exposure,
                                      noise=noise, lighting=lighting, occlusions=occlusions, seed=seed,
                                      blur_samples=blur_samples)
        self.housing_offset = float(housing_offset)
        self.core_offset = float(core_offset)
        self.rendered = 0
        self.skipped = 0
        self.restarts = 0
        self._times: collections.deque[float] = collections.deque()
        self._housing: collections.deque[float] = collections.deque()
        self._core: collections.deque[float] = collections.deque()
        self._next_index: int | None = None

    def add_state(self, time_ns: int, x: float, xi: float) -> list[RenderedFrame]:
        """One state sample (ns, housing position x m, core offset xi m): the frames it completes."""
        time_s = time_ns * 1e-9
        half = self.camera.exposure / 2.0
        if self._times and time_s <= self._times[-1]:
            if time_s == self._times[-1]:
                return []
            self._times.clear()
            self._housing.clear()
            self._core.clear()
            self._next_index = None
            self.restarts += 1
        first_covered = math.ceil((time_s + half) * self.camera.fps - 1e-9)
        if self._next_index is None:
            self._next_index = first_covered
        elif time_s - self._times[-1] > MAX_STATE_GAP and first_covered > self._next_index:
            self.skipped += first_covered - self._next_index
            self._next_index = first_covered
        self._times.append(time_s)
        self._housing.append(x + self.housing_offset)
        self._core.append(x + xi + self.core_offset)
        while self._times[0] < time_s - STATE_HISTORY:
            self._times.popleft()
            self._housing.popleft()
            self._core.popleft()
        frames = []
        while self.camera.frame_time(self._next_index) + half <= time_s + 1e-12:
            frames.append(self.camera.frame(self._next_index))
            self._next_index += 1
        self.rendered += len(frames)
        return frames

    def _trajectory(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        at = np.fromiter(self._times, dtype=np.float64, count=len(self._times))
        housing = np.fromiter(self._housing, dtype=np.float64, count=len(self._housing))
        core = np.fromiter(self._core, dtype=np.float64, count=len(self._core))
        return np.interp(times, at, housing), np.interp(times, at, core)
