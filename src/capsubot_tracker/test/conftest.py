"""Fixtures of the tracker's tests: a simulated run of the robot and a camera filming it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from capsubot_tracker.pipeline import MarkerTracker
from capsubot_tracker.rendering import RenderedFrame, SimulatedCamera

#: The core marker's centre ahead of the housing marker's (m), so the two never overlap.
CORE_MARKER_AHEAD = 0.035


@pytest.fixture(scope='session')
def simulated_run():
    """Marker positions (m) of a simulated run as a trajectory for SimulatedCamera: the exact
    model (Table 1) driven at T = 60 ms, tau = 0.7 from rest for 2.5 s, sampled at 20 kHz
    (housing travels ~35 mm, the core oscillates +-8 mm relative to it at up to 0.6 m/s)."""
    from capsubot_sim.simulator import ScheduleRequest, Simulator

    simulator = Simulator(state_rate=20_000.0)
    voltages = [simulator.supply.max_voltage] * 42 + [0.0] * 18
    assert simulator.submit(ScheduleRequest(start_ns=0, step=0.001, voltages=voltages)).accepted
    states = simulator.advance(2_500_000_000).states
    times = states.time_ns * 1e-9
    housing = states.x.copy()
    core = states.x + states.xi + CORE_MARKER_AHEAD

    def trajectory(at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.interp(at, times, housing), np.interp(at, times, core)

    return trajectory


@dataclasses.dataclass
class TrackedRun:
    """What the tracker made of a camera's frames, beside the truth (m; NaN = no position)."""

    frames: list[RenderedFrame]
    housing: np.ndarray
    core: np.ndarray
    problems: list[str | None]

    def errors(self, name: str, *, relative: bool = False) -> np.ndarray:
        """Position minus truth for frames with a position (m). relative: less the housing's
        mean error, for a tracker whose origin is its own (the first housing position seen,
        without a rail calibration); one offset for both markers."""
        errors = self._raw_errors(name)
        return errors - np.mean(self._raw_errors('housing')) if relative else errors

    def _raw_errors(self, name: str) -> np.ndarray:
        measured = getattr(self, name)
        truth = np.array([getattr(frame, name) for frame in self.frames])
        have = np.isfinite(measured)
        return (measured - truth)[have]

    def visible(self, name: str) -> np.ndarray:
        return np.array([getattr(frame, f'{name}_visible') for frame in self.frames])


@pytest.fixture
def track():
    """track(camera, tracker, count) -> TrackedRun of the camera's first `count` frames."""

    def run(camera: SimulatedCamera, tracker: MarkerTracker, count: int) -> TrackedRun:
        frames, housing, core, problems = [], [], [], []
        for frame in camera.frames(count):
            result = tracker.process(frame.image, frame.stamp_ns)
            frames.append(dataclasses.replace(frame, image=np.empty((0, 0), np.uint8)))
            housing.append(np.nan if result.housing is None else result.housing)
            core.append(np.nan if result.core is None else result.core)
            problems.append(result.problem)
        return TrackedRun(frames, np.array(housing), np.array(core), problems)

    return run
