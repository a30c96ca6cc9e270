"""The tracking pipeline: grayscale frames with exposure stamps in, rail positions out.

    tracker = MarkerTracker(TrackerConfig(rail_calibration=load_rail_calibration(path)))
    for gray, stamp_ns in frames:
        result = tracker.process(gray, stamp_ns)
        if result.housing is not None and result.core is not None:
            publish(result.stamp_ns, result.housing, result.core)
    tracker.statistics()   # counters, rates, latency, scale, rate check

Per frame: markers (detection), their corners undistorted (camera
calibration, when given), centres projected on the rail axis and scaled to
metres (geometry). A marker not found, a frame whose stamp is not after
the previous one, a frame of another size than the stream's (or the
calibrations'), or a frame before the axis or scale is known gives no
position for that marker, and `TrackedFrame.problem` says why.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from capsubot_tracker.calibration_files import CameraCalibration, RailCalibration
from capsubot_tracker.detection import (
    DEFAULT_SEARCH_MARGIN,
    FrameDetection,
    MarkerDetector,
    MarkerLayout,
    MarkerObservation,
)
from capsubot_tracker.geometry import (
    DEFAULT_AXIS_MIN_TRAVEL,
    DEFAULT_SCALE_WINDOW,
    AxisFromMotion,
    MarkerScale,
    RailAxis,
    rail_calibration_geometry,
)
from capsubot_tracker.health import DEFAULT_HEALTH_WINDOW, RateRequirement, TrackerHealth, TrackerStatistics
from capsubot_tracker.outline import outline_from_edges, quadrilateral_centre, quadrilateral_side


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Everything the tracker needs to know (SI units).

    rail_calibration: scale and axis from two points; without it the scale
        comes from the markers' printed side and the axis from the motion.
    camera_calibration: lens distortion removed from the points when given.
    scale_window: marker sightings in the scale's running median (marker scale only).
    axis_min_travel: travel along a line before the axis from motion is fixed (m).
    axis_reversed: positions grow towards the image's -x (-y) instead (axis from motion
        only; a rail calibration's positions grow from point_a towards point_b).
    search_margin: window around the last corners searched first (marker sides; 0: whole frames).
    rate_requirement, health_window: the detection-rate check and the window of stamps (s)
        the rates and latencies cover.
    """

    layout: MarkerLayout = dataclasses.field(default_factory=MarkerLayout)
    rail_calibration: RailCalibration | None = None
    camera_calibration: CameraCalibration | None = None
    scale_window: int = DEFAULT_SCALE_WINDOW
    axis_min_travel: float = DEFAULT_AXIS_MIN_TRAVEL
    axis_reversed: bool = False
    search_margin: float = DEFAULT_SEARCH_MARGIN
    rate_requirement: RateRequirement = dataclasses.field(default_factory=RateRequirement)
    health_window: float = DEFAULT_HEALTH_WINDOW

    def __post_init__(self) -> None:
        if not (0.0001 <= self.axis_min_travel <= 1.0):
            raise ValueError(f'axis_min_travel must be in [0.0001, 1] m, got {self.axis_min_travel!r}')
        if self.axis_reversed and self.rail_calibration is not None:
            raise ValueError('axis_reversed applies to the axis from motion; with a rail calibration '
                             'positions grow from point_a towards point_b (swap them instead)')
        sizes = {(c.image_width, c.image_height) for c in (self.rail_calibration, self.camera_calibration)
                 if c is not None}
        if len(sizes) > 1:
            raise ValueError(f'the rail and camera calibrations are for different image sizes: {sorted(sizes)}')

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) the calibrations were made for (px), None without calibrations."""
        for calibration in (self.rail_calibration, self.camera_calibration):
            if calibration is not None:
                return calibration.image_width, calibration.image_height
        return None


@dataclasses.dataclass(frozen=True)
class TrackedFrame:
    """One frame's result: positions along the rail (m) at the exposure stamp (ns), each None
    when not measured; the detection (None for a refused frame); the scale used (m/px); the
    centres in undistorted pixels; and a sentence on what is missing."""

    stamp_ns: int
    housing: float | None
    core: float | None
    detection: FrameDetection | None
    metres_per_pixel: float | None
    housing_centre: np.ndarray | None
    core_centre: np.ndarray | None
    problem: str | None


class MarkerTracker:
    """Frames (2-D uint8 grayscale, exposure stamp in ns) -> TrackedFrame; see the module."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.detector = MarkerDetector(self.config.layout, search_margin=self.config.search_margin)
        self.health = TrackerHealth(self.config.rate_requirement, self.config.health_window)
        self._image_size = self.config.image_size
        self._last_stamp_ns: int | None = None
        self._marker_scale = MarkerScale(self.config.scale_window)
        self._axis_from_motion = AxisFromMotion(reversed=self.config.axis_reversed)
        self._fixed_scale: float | None = None
        self.axis: RailAxis | None = None
        if self.config.rail_calibration is not None:
            self.axis, self._fixed_scale = rail_calibration_geometry(self.config.rail_calibration,
                                                                     self.config.camera_calibration)

    @property
    def metres_per_pixel(self) -> float | None:
        """The scale in use (m/px), None until a marker was measured (marker scale)."""
        return self._fixed_scale if self._fixed_scale is not None else self._marker_scale.value

    def statistics(self) -> TrackerStatistics:
        return self.health.statistics()

    def restart(self) -> None:
        """A new stream from the same camera (its clock jumped back, the driver restarted):
        forget the last stamp, the search windows and the recent rates; keep the axis, the
        scale and the counters. Without it, every frame stamped before the last is refused."""
        self._last_stamp_ns = None
        self.detector.reset()
        self.health.restart()

    def process(self, gray: np.ndarray, stamp_ns: int, *, started_ns: int | None = None) -> TrackedFrame:
        """Track one frame. started_ns: time.perf_counter_ns() when the caller began with this
        frame (before decoding it, say), so the latency covers that too; now by default."""
        started_ns = time.perf_counter_ns() if started_ns is None else started_ns
        refusal = self._refusal(gray, stamp_ns)
        if refusal is not None:
            self.health.rejected()
            return TrackedFrame(stamp_ns, None, None, None, self.metres_per_pixel, None, None, refusal)
        self._last_stamp_ns = stamp_ns
        detection = self.detector.detect(gray)
        centres: dict[str, np.ndarray | None] = {}
        for name, observation in (('housing', detection.housing), ('core', detection.core)):
            centres[name] = None if observation is None else self._measure(observation)
        scale = self.metres_per_pixel
        problems = [detection.problem(self.config.layout)]
        if self.axis is None and scale is not None:
            self.axis = self._axis_from_motion.add(centres['housing'], centres['core'],
                                                   self.config.axis_min_travel / scale)
            if self.axis is None:
                progress = self._axis_from_motion.extent_px * scale
                problems.append(f'rail axis not known yet: the markers moved {1000 * progress:.2f} mm along '
                                f'a line of the {1000 * self.config.axis_min_travel:.2f} mm needed '
                                '(or give a rail calibration)')
        positions: dict[str, float | None] = {'housing': None, 'core': None}
        if self.axis is not None and scale is not None:
            for name, centre in centres.items():
                if centre is not None:
                    positions[name] = float(self.axis.along(centre)) * scale
        latency = (time.perf_counter_ns() - started_ns) * 1e-9
        self.health.accepted(stamp_ns, positions['housing'] is not None, positions['core'] is not None,
                             latency, scale)
        problem = '; '.join(p for p in problems if p) or None
        return TrackedFrame(stamp_ns, positions['housing'], positions['core'], detection, scale,
                            centres['housing'], centres['core'], problem)

    def _measure(self, observation: MarkerObservation) -> np.ndarray:
        """The marker's centre in undistorted pixels; adds its side to the marker scale."""
        camera = self.config.camera_calibration
        outline: np.ndarray | None
        if camera is None:
            outline, corners = observation.outline, observation.corners
        else:
            corners = camera.undistort_points(observation.corners)
            usable = np.isfinite(observation.edge_points).all(axis=2)
            edges = np.full_like(observation.edge_points, np.nan)
            edges[usable] = camera.undistort_points(observation.edge_points[usable])
            outline = outline_from_edges(edges, corners)
            outline = outline if np.isfinite(outline).all() else None
        if outline is None:
            return quadrilateral_centre(corners)
        if self._fixed_scale is None:
            self._marker_scale.add(self.config.layout.side_of(observation.marker_id), quadrilateral_side(outline))
        return quadrilateral_centre(outline)

    def _refusal(self, gray: np.ndarray, stamp_ns: int) -> str | None:
        """Why this frame cannot be tracked, or None."""
        if gray.ndim != 2 or gray.dtype != np.uint8:
            return f'frame is {gray.ndim}-D {gray.dtype}; the tracker needs 2-D uint8 grayscale'
        size = (gray.shape[1], gray.shape[0])
        if self._image_size is None:
            self._image_size = size
        elif size != self._image_size:
            source = 'the calibrations are' if self.config.image_size else 'the stream is'
            return f'frame is {size[0]}x{size[1]} px, {source} {self._image_size[0]}x{self._image_size[1]} px'
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            return (f'stamp {stamp_ns} ns is not after the previous frame\'s {self._last_stamp_ns} ns '
                    f'({(stamp_ns - self._last_stamp_ns) * 1e-6:+.3f} ms): frame refused')
        return None
