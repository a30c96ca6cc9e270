"""From marker pixels to metres along the rail: the rail axis and the image scale.

Position along the rail = (marker centre - origin) . direction * scale, in
undistorted pixel coordinates (lens distortion removed from the points
first, when a camera calibration is given).

The axis comes from a rail calibration (point_a -> point_b, origin at
point_a) or from the motion (`AxisFromMotion`): both markers move along the
rail, so the principal direction of their centres, each taken about its
own mean, is the rail's; the core's oscillation inside the housing gives it
even while the robot hardly travels. The scale comes from the rail
calibration (distance / pixel distance of its two points) or from the
markers' printed side (`MarkerScale`: running median of side / side in
pixels).
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from capsubot_tracker.calibration_files import CameraCalibration, RailCalibration

#: The axis from motion is taken once the markers spread this far along a line (m).
DEFAULT_AXIS_MIN_TRAVEL = 0.003
#: ... and their scatter across it is at most this fraction of the spread along it.
AXIS_MAX_ACROSS_RATIO = 0.1
#: ... from at least this many centres (both markers count).
AXIS_MIN_SAMPLES = 10
#: Centres of each marker kept while the axis is not known yet (the latest ones).
AXIS_MAX_SAMPLES = 2048
#: Marker sightings the scale's running median covers (both markers count).
DEFAULT_SCALE_WINDOW = 241


@dataclasses.dataclass(frozen=True, eq=False)
class RailAxis:
    """A line in the (undistorted) image: origin (px) and unit direction of growing positions."""

    origin: np.ndarray
    direction: np.ndarray

    def __post_init__(self) -> None:
        norm = float(np.linalg.norm(self.direction))
        if not math.isclose(norm, 1.0, rel_tol=1e-9):
            raise ValueError(f'direction must be a unit vector, got length {norm}')

    def along(self, points: np.ndarray) -> np.ndarray:
        """Distance (px) of each point's projection from the origin, signed along direction."""
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.direction

    def endpoints(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the axis line enters and leaves a width x height image (px), for drawing."""
        crossings = []
        for axis, limit in ((0, -0.5), (0, width - 0.5), (1, -0.5), (1, height - 0.5)):
            if abs(self.direction[axis]) < 1e-12:
                continue
            point = self.origin + (limit - self.origin[axis]) / self.direction[axis] * self.direction
            if -0.5 - 1e-9 <= point[0] <= width - 0.5 + 1e-9 and -0.5 - 1e-9 <= point[1] <= height - 0.5 + 1e-9:
                crossings.append(point)
        if len(crossings) < 2:
            return None
        crossings.sort(key=lambda p: float(self.along(p)))
        return crossings[0], crossings[-1]


def rail_calibration_geometry(calibration: RailCalibration,
                              camera: CameraCalibration | None = None) -> tuple[RailAxis, float]:
    """The axis (origin point_a, towards point_b) and the scale (m/px) of a rail calibration,
    its points undistorted with `camera` when given."""
    points = np.array([calibration.point_a, calibration.point_b], dtype=np.float64)
    if camera is not None:
        points = camera.undistort_points(points)
    span = points[1] - points[0]
    length = float(np.linalg.norm(span))
    return RailAxis(points[0], span / length), calibration.distance / length


def principal_direction(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Unit direction of largest spread of centred points (N, 2), the extent (max - min, px)
    along it and the RMS distance across it (px). Oriented towards +x (+y for a vertical line)."""
    _, singular, rows = np.linalg.svd(points, full_matrices=False)
    direction = rows[0]
    if abs(direction[0]) < 1e-9 * abs(direction[1]):
        direction = direction if direction[1] > 0 else -direction
    elif direction[0] < 0:
        direction = -direction
    along = points @ direction
    across_rms = float(singular[1] / math.sqrt(len(points))) if len(singular) > 1 else 0.0
    return direction, float(along.max() - along.min()), across_rms


class AxisFromMotion:
    """The rail axis from marker centres (undistorted px) as the robot moves.

    Each marker's centres are taken about their own mean and pooled; the axis
    is fixed once at least AXIS_MIN_SAMPLES centres extend along the principal
    direction by min_travel_px with a scatter across it below
    AXIS_MAX_ACROSS_RATIO of that extent. Origin: the first housing centre seen. reversed: positions
    grow towards -x (-y for a vertical rail) instead of +x (+y).
    """

    def __init__(self, *, reversed: bool = False):
        self.reversed = reversed
        self._centres: dict[str, collections.deque[np.ndarray]] = {
            name: collections.deque(maxlen=AXIS_MAX_SAMPLES) for name in ('housing', 'core')}
        self._origin: np.ndarray | None = None
        self.axis: RailAxis | None = None
        self.extent_px = 0.0
        self.across_px = 0.0

    def add(self, housing: np.ndarray | None, core: np.ndarray | None, min_travel_px: float) -> RailAxis | None:
        """Add this frame's centres (px, None where not found); the axis once it is known."""
        if self.axis is not None:
            return self.axis
        if housing is not None and self._origin is None:
            self._origin = np.array(housing, dtype=np.float64)
        for name, centre in (('housing', housing), ('core', core)):
            if centre is not None:
                self._centres[name].append(np.array(centre, dtype=np.float64))
        pooled = [np.array(c) - np.mean(c, axis=0) for c in self._centres.values() if len(c) >= 2]
        if not pooled or self._origin is None:
            return None
        direction, self.extent_px, self.across_px = principal_direction(np.concatenate(pooled))
        if (sum(len(p) for p in pooled) >= AXIS_MIN_SAMPLES and self.extent_px >= min_travel_px
                and self.across_px <= AXIS_MAX_ACROSS_RATIO * self.extent_px):
            self.axis = RailAxis(self._origin, -direction if self.reversed else direction)
            self._centres.clear()
        return self.axis


class MarkerScale:
    """Image scale (m/px) from the markers' printed side: the running median of
    side / side_px over the last `window` sightings."""

    def __init__(self, window: int = DEFAULT_SCALE_WINDOW):
        if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window <= 100_000:
            raise ValueError(f'scale window must be an integer in [1, 100000] sightings, got {window!r}')
        self._samples: collections.deque[float] = collections.deque(maxlen=window)
        self.value: float | None = None

    def add(self, side: float, side_px: float) -> float:
        """One sighting of a marker of printed side `side` (m) measured `side_px` (px); the scale."""
        self._samples.append(side / side_px)
        self.value = float(np.median(self._samples))
        return self.value
