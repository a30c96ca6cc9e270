"""A simulated camera: the two markers drawn at given rail positions, for tests and demos.

`MarkerRenderer` draws the housing and core markers (with a white quiet
zone of one cell) at positions along the rail (m) into a grayscale frame,
by exact area sampling: each pixel gets the mean of the scene over its
square, computed separably (coverage of the marker's cells along and across
the rail), so edges land where the geometry puts them, to far below 0.01 px.
Motion blur is the mean over the positions the marker passes during the
exposure. A rail at an angle is rendered level and rotated (bilinear); a
lens (`CameraCalibration`) distorts the ideal frame with its model.

`SimulatedCamera` turns a trajectory (positions as functions of time) into
frames at a frame rate with an exposure time, sensor noise, lighting steps
and occlusions of one marker, deterministic for a seed: frame k's noise
comes from numpy's generator seeded with (seed, k), so any frame can be
rendered alone. Each frame is stamped at the middle of its exposure, where
a marker blurred by uniform motion has its centre.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Collection, Iterator

import cv2
import numpy as np

from capsubot_tracker.calibration_files import CameraCalibration, RailCalibration
from capsubot_tracker.detection import MarkerLayout, predefined_dictionary

MARKERS = ('housing', 'core')
#: Positions sampled per exposure for motion blur.
DEFAULT_BLUR_SAMPLES = 16


@dataclasses.dataclass(frozen=True)
class CameraView:
    """The simulated camera: image size, scale and where the rail lies in the image.

    rail_origin: image point (px) of rail position 0 (marker centres lie on the rail line).
    rail_angle: angle of growing rail positions from the image's +x towards +y (rad).
    background, paper, ink: grey levels of the scene, of the markers' white and black.
    """

    width: int = 640
    height: int = 240
    metres_per_pixel: float = 0.0002
    rail_origin: tuple[float, float] = (100.0, 120.0)
    rail_angle: float = 0.0
    background: float = 110.0
    paper: float = 225.0
    ink: float = 25.0

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError(f'image size must be in [16, 8192] px, got {self.width}x{self.height}')
        if not (math.isfinite(self.metres_per_pixel) and 1e-6 <= self.metres_per_pixel <= 0.01):
            raise ValueError(f'metres_per_pixel must be in [1e-6, 0.01] m/px, got {self.metres_per_pixel!r}')
        if not abs(self.rail_angle) <= math.pi:
            raise ValueError(f'rail_angle must be in [-pi, pi] rad, got {self.rail_angle!r}')

    def image_point(self, position: float) -> np.ndarray:
        """Image point (px) of a rail position (m)."""
        distance = position / self.metres_per_pixel
        return np.array(self.rail_origin) + distance * np.array([math.cos(self.rail_angle),
                                                                 math.sin(self.rail_angle)])


class MarkerRenderer:
    """Draws the layout's two markers into frames of a CameraView (uint8 grayscale)."""

    def __init__(self, layout: MarkerLayout | None = None, view: CameraView | None = None, *,
                 lens: CameraCalibration | None = None):
        self.layout = layout or MarkerLayout()
        self.view = view or CameraView()
        self.lens = lens
        dictionary = predefined_dictionary(self.layout.dictionary)
        cells = dictionary.markerSize + 2
        self._cells = {}
        for name, marker_id in (('housing', self.layout.housing_id), ('core', self.layout.core_id)):
            bits = cv2.aruco.generateImageMarker(dictionary, marker_id, cells, borderBits=1) > 0
            values = np.full((cells + 2, cells + 2), self.view.paper)  # one cell of quiet zone
            values[1:-1, 1:-1] = np.where(bits, self.view.paper, self.view.ink)
            self._cells[name] = values - self.view.background
        self._cell_count = cells
        self._lens_maps = self._distortion_maps() if lens is not None else None

    def marker_corners(self, name: str, position: float) -> np.ndarray:
        """The (4, 2) corners (px, ArUco's order) of a marker centred at a rail position (m),
        before lens distortion."""
        half = self.layout.side_of(self._id(name)) / self.view.metres_per_pixel / 2.0
        square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        c, s = math.cos(self.view.rail_angle), math.sin(self.view.rail_angle)
        return self.view.image_point(position) + square @ np.array([[c, s], [-s, c]])

    def paper_corners(self, name: str, position: float) -> np.ndarray:
        """The (4, 2) corners (px) of the marker with its quiet zone, in the raw frame."""
        corners = self.marker_corners(name, position)
        centre = corners.mean(axis=0)
        return self.to_raw(centre + (corners - centre) * (self._cell_count + 2) / self._cell_count)

    def to_raw(self, points: np.ndarray) -> np.ndarray:
        """Ideal image points (N, 2, px) to where the lens shows them (unchanged without a lens)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return points if self.lens is None else _distort(self.lens, points)

    def rail_calibration(self, position_a: float, position_b: float) -> RailCalibration:
        """The rail calibration a lab would read off this camera's raw frames: the image
        points of two rail positions (m) and their distance."""
        point_a, point_b = self.to_raw(np.array([self.view.image_point(position_a),
                                                 self.view.image_point(position_b)]))
        return RailCalibration(self.view.width, self.view.height, (float(point_a[0]), float(point_a[1])),
                               (float(point_b[0]), float(point_b[1])), abs(position_b - position_a))

    def render(self, housing: np.ndarray | None, core: np.ndarray | None, *,
               covered: Collection[str] = (), gain: float = 1.0,
               noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        """A frame with each marker at its positions (m along the rail) during the exposure.

        housing, core: positions sampled evenly over the exposure (one = no
            blur); None leaves that marker out of the picture.
        covered: markers hidden under an occluder (a grey card over marker and quiet zone).
        gain: lighting, multiplies every grey level. noise: sensor noise (grey levels, std),
            Gaussian from OpenCV's generator seeded from rng.
        """
        for name in covered:
            if name not in MARKERS:
                raise ValueError(f'covered names {name!r}; markers are {", ".join(MARKERS)}')
        view = self.view
        level: np.ndarray = np.zeros((view.height, view.width), dtype=np.float32)
        for name, path in (('housing', housing), ('core', core)):
            if path is None:
                continue
            values = self._cells[name]
            if name in covered:
                values = np.full((values.shape[0] + 2, values.shape[1] + 2), 0.6 * view.background - view.background)
            self._add_patch(level, values, self.layout.side_of(self._id(name)) / self._cell_count,
                            np.atleast_1d(np.asarray(path, dtype=np.float64)))
        if view.rail_angle != 0.0:
            rotation = cv2.getRotationMatrix2D(view.rail_origin, -math.degrees(view.rail_angle), 1.0)
            level = cv2.warpAffine(level, rotation, (view.width, view.height), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        if self._lens_maps is not None:
            level = cv2.remap(level, *self._lens_maps, interpolation=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        image = (level + np.float32(view.background)) * np.float32(gain)
        if noise > 0.0:
            if rng is None:
                raise ValueError('noise needs an rng (numpy.random.Generator)')
            noise_image = np.empty_like(image)
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))  # OpenCV's generator: 5x numpy's speed
            cv2.randn(noise_image, np.array([0.0]), np.array([noise]))
            image += noise_image
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)

    def _id(self, name: str) -> int:
        return self.layout.housing_id if name == 'housing' else self.layout.core_id

    def _add_patch(self, level: np.ndarray, values: np.ndarray, cell_m: float, path: np.ndarray) -> None:
        """Add a grid of cells (values relative to the background), centred on the rail line at
        each position of `path`, averaged over the path, in level-rail coordinates."""
        view = self.view
        cell = cell_m / view.metres_per_pixel
        rows, cols = values.shape
        u0, v0 = view.rail_origin
        row_edges = v0 - rows * cell / 2.0 + cell * np.arange(rows + 1)
        col_edges = (u0 + path / view.metres_per_pixel)[:, None] - cols * cell / 2.0 + cell * np.arange(cols + 1)
        r0, r1 = _pixel_span(row_edges, view.height)
        c0, c1 = _pixel_span(col_edges, view.width)
        if r1 <= r0 or c1 <= c0:
            return
        across = _coverage(row_edges, r0, r1)
        along = _coverage(col_edges, c0, c1).mean(axis=0)
        level[r0:r1, c0:c1] += (across @ values.astype(np.float32) @ along.T).astype(np.float32)

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For each pixel of the distorted frame, the ideal-frame point it shows."""
        assert self.lens is not None
        if (self.lens.image_width, self.lens.image_height) != (self.view.width, self.view.height):
            raise ValueError(f'lens calibration is for {self.lens.image_width}x{self.lens.image_height}, '
                             f'the view is {self.view.width}x{self.view.height}')
        columns, rows = np.meshgrid(np.arange(self.view.width, dtype=np.float64),
                                    np.arange(self.view.height, dtype=np.float64))
        ideal = self.lens.undistort_points(np.column_stack([columns.ravel(), rows.ravel()]))
        shape = (self.view.height, self.view.width)
        return (ideal[:, 0].reshape(shape).astype(np.float32), ideal[:, 1].reshape(shape).astype(np.float32))


def _pixel_span(edges: np.ndarray, pixels: int) -> tuple[int, int]:
    """The pixels (start, stop) of 0..pixels whose spans [i - 0.5, i + 0.5] meet edges' range."""
    return max(0, math.floor(edges.min() + 0.5)), min(pixels, math.ceil(edges.max() + 0.5))


def _coverage(edges: np.ndarray, start: int, stop: int) -> np.ndarray:
    """(..., stop - start, cells): the length of pixel i's span [i - 0.5, i + 0.5] inside each
    cell [edges[..., k], edges[..., k + 1]] (px), for pixels start..stop."""
    inside = np.clip(edges[..., np.newaxis, :] - (np.arange(start, stop)[:, np.newaxis] - 0.5), 0.0, 1.0)
    return np.diff(inside, axis=-1)


@dataclasses.dataclass(frozen=True)
class Occlusion:
    """A marker ('housing' or 'core') covered for frames whose exposure middle is in [start, stop) s."""

    marker: str
    start: float
    stop: float

    def __post_init__(self) -> None:
        if self.marker not in MARKERS:
            raise ValueError(f'occlusion marker must be one of {", ".join(MARKERS)}, got {self.marker!r}')
        if not self.stop > self.start:
            raise ValueError(f'occlusion stop must be after start, got [{self.start}, {self.stop}) s')


@dataclasses.dataclass(frozen=True)
class LightingStep:
    """From `time` (s) on, every grey level is multiplied by `gain` (lights dimmed or raised)."""

    time: float
    gain: float


@dataclasses.dataclass(frozen=True)
class RenderedFrame:
    """A simulated frame and its truth: stamp (ns, middle of the exposure), the markers'
    positions at the stamp (m) and whether each shows whole in the frame."""

    index: int
    stamp_ns: int
    image: np.ndarray
    housing: float
    core: float
    housing_visible: bool
    core_visible: bool


Trajectory = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class SimulatedCamera:
    """Frames of a trajectory: times (s, array) -> (housing, core) marker positions (m, arrays).

    fps: frame rate (Hz). exposure: exposure time (s, <= 1 / fps). noise: sensor noise (grey
    levels, std). start_time: time of frame 0's exposure middle (s).
    """

    def __init__(self, renderer: MarkerRenderer, trajectory: Trajectory, *, fps: float,
                 exposure: float, noise: float = 0.0, lighting: Collection[LightingStep] = (),
                 occlusions: Collection[Occlusion] = (), seed: int = 0, start_time: float = 0.0,
                 blur_samples: int = DEFAULT_BLUR_SAMPLES):
        if not (math.isfinite(fps) and 0.0 < fps <= 10_000.0):
            raise ValueError(f'fps must be in (0, 10000] Hz, got {fps!r}')
        if not (0.0 <= exposure <= 1.0 / fps):
            raise ValueError(f'exposure must be in [0, 1/fps = {1.0 / fps:.6g}] s, got {exposure!r}')
        self.renderer = renderer
        self.trajectory = trajectory
        self.fps = float(fps)
        self.exposure = float(exposure)
        self.noise = float(noise)
        self.lighting = sorted(lighting, key=lambda step: step.time)
        self.occlusions = tuple(occlusions)
        self.seed = int(seed)
        self.start_time = float(start_time)
        self.blur_samples = max(1, int(blur_samples)) if exposure > 0.0 else 1

    def frame_time(self, index: int) -> float:
        """Middle of frame `index`'s exposure (s)."""
        return self.start_time + index / self.fps

    def frame(self, index: int) -> RenderedFrame:
        middle = self.frame_time(index)
        offsets = (np.arange(self.blur_samples) + 0.5) / self.blur_samples - 0.5
        times = middle + self.exposure * offsets if self.blur_samples > 1 else np.array([middle])
        housing_path, core_path = (np.asarray(p, dtype=np.float64) for p in self.trajectory(times))
        housing_now, core_now = (float(p[0]) for p in self.trajectory(np.array([middle])))
        covered = {o.marker for o in self.occlusions if o.start <= middle < o.stop}
        gain = 1.0
        for step in self.lighting:
            if middle >= step.time:
                gain = step.gain
        image = self.renderer.render(housing_path, core_path, covered=covered, gain=gain, noise=self.noise,
                                     rng=np.random.default_rng((self.seed, index)))
        return RenderedFrame(
            index=index, stamp_ns=round(middle * 1e9), image=image, housing=housing_now, core=core_now,
            housing_visible='housing' not in covered and self._inside('housing', housing_path),
            core_visible='core' not in covered and self._inside('core', core_path))

    def frames(self, count: int) -> Iterator[RenderedFrame]:
        for index in range(count):
            yield self.frame(index)

    def _inside(self, name: str, path: np.ndarray) -> bool:
        """The marker and its quiet zone lie inside the frame at every position of the exposure."""
        view = self.renderer.view
        for position in (path.min(), path.max()):
            corners = self.renderer.paper_corners(name, float(position))
            if corners.min() < 0 or np.any(corners.max(axis=0) > (view.width - 1, view.height - 1)):
                return False
        return True


def _distort(lens: CameraCalibration, points: np.ndarray) -> np.ndarray:
    """Ideal pixel points to the raw (distorted) image of `lens`."""
    normalised = cv2.undistortPoints(points.reshape(-1, 1, 2), lens.camera_matrix, None).reshape(-1, 2)
    object_points = np.column_stack([normalised, np.ones(len(normalised))])
    zero = np.zeros(3)
    if lens.distortion_model == 'equidistant':
        projected, _ = cv2.fisheye.projectPoints(object_points.reshape(-1, 1, 3), zero, zero,
                                                 lens.camera_matrix, lens.distortion_coefficients)
    else:
        projected, _ = cv2.projectPoints(object_points, zero, zero, lens.camera_matrix,
                                         lens.distortion_coefficients)
    return projected.reshape(-1, 2)
