"""Detection of the housing and core ArUco markers in a grayscale frame (pixels).

`MarkerDetector.detect` runs OpenCV's `cv2.aruco.ArucoDetector` with
sub-pixel corner refinement and reports, per frame, each of the two markers
found or not (`None`, never a zero or a held value), with its four corners,
centre and side length in pixels. Image coordinates are OpenCV's: x to the
right, y down, the centre of pixel (column j, row i) at (j, i).

Centre and side come from the marker's outline, fitted to its edges
(capsubot_tracker.outline), not from ArUco's corners.

Speed: MarkerDetector searches windows around the last positions with one
threshold window fitted to the marker size, and falls back to whole-frame
searches (see the class). A frame in which the same id appears twice (a
reflection, a second print) reports that marker as not found.
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from capsubot_tracker.outline import edge_points, outline_from_edges, quadrilateral_centre, quadrilateral_side

#: Default ArUco dictionary, ids and printed side (the black square, m).
DEFAULT_DICTIONARY = '4X4_50'
DEFAULT_HOUSING_ID = 0
DEFAULT_CORE_ID = 1
DEFAULT_MARKER_SIDE = 0.020
#: While a marker stays missing, OpenCV's default search also runs every this many frames.
FULL_SEARCH_EVERY = 8
#: Window searched around a marker's last corners: this many marker sides on each side.
DEFAULT_SEARCH_MARGIN = 0.6
#: Pixels of replicated border around every image searched: OpenCV's detector misses a marker
#: whose white margin ends 2-8 px from the image's edge (found touching it, or 10 px or more
#: away), at any marker size; with the edge's pixels repeated outwards it finds it.
BORDER_PAD = 16


def dictionary_names() -> tuple[str, ...]:
    """The predefined ArUco dictionaries OpenCV knows ('4X4_50', ..., 'APRILTAG_36H11')."""
    names = {name[len('DICT_'):] for name in dir(cv2.aruco) if name.startswith('DICT_')}
    return tuple(sorted(name for name in names if name.upper() == name))


def predefined_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The ArUco dictionary called `name` ('4x4_50' or 'DICT_4X4_50', any case)."""
    key = name.upper().removeprefix('DICT_')
    if key not in dictionary_names():
        raise ValueError(f'unknown ArUco dictionary {name!r}; known: {", ".join(dictionary_names())}')
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, 'DICT_' + key))


@dataclasses.dataclass(frozen=True)
class MarkerLayout:
    """Which markers to look for and their printed size.

    dictionary: predefined ArUco dictionary name (dictionary_names()).
    housing_id, core_id: marker ids on the housing (coil) and on the core.
    housing_side, core_side: printed side of each marker's black square (m).
    """

    dictionary: str = DEFAULT_DICTIONARY
    housing_id: int = DEFAULT_HOUSING_ID
    core_id: int = DEFAULT_CORE_ID
    housing_side: float = DEFAULT_MARKER_SIDE
    core_side: float = DEFAULT_MARKER_SIDE

    def __post_init__(self) -> None:
        size = predefined_dictionary(self.dictionary).bytesList.shape[0]
        for name in ('housing_id', 'core_id'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < size:
                raise ValueError(f'{name} must be an integer in [0, {size - 1}] '
                                 f'(dictionary {self.dictionary} has {size} markers), got {value!r}')
        if self.housing_id == self.core_id:
            raise ValueError(f'housing_id and core_id must differ, both are {self.housing_id}')
        for name in ('housing_side', 'core_side'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.001 <= value <= 1.0):
                raise ValueError(f'{name} must be in [0.001, 1] m, got {value!r}')

    def side_of(self, marker_id: int) -> float:
        """Printed side (m) of the marker with this id."""
        return self.housing_side if marker_id == self.housing_id else self.core_side


@dataclasses.dataclass(frozen=True)
class MarkerObservation:
    """One marker found in one frame (pixels, OpenCV image coordinates).

    corners: (4, 2) float64, the marker's top-left, top-right, bottom-right
        and bottom-left corners as printed (ArUco's order).
    edge_points: (4, EDGE_PROFILES, 2) float64, points on the outer edges of the
        black border (top, right, bottom, left), NaN where a profile was unusable.
    outline: (4, 2) corners from lines fitted to the edge points (outline_from_edges),
        None when an edge had too few usable points.
    """

    marker_id: int
    corners: np.ndarray
    edge_points: np.ndarray
    outline: np.ndarray | None

    @property
    def centre(self) -> np.ndarray:
        """Intersection of the outline's diagonals (px; of the corners without an outline):
        the printed centre, also under perspective."""
        return quadrilateral_centre(self.corners if self.outline is None else self.outline)

    @property
    def side(self) -> float | None:
        """Mean edge length of the outline (px); None without an outline."""
        return None if self.outline is None else quadrilateral_side(self.outline)


@dataclasses.dataclass(frozen=True)
class FrameDetection:
    """What one frame showed.

    housing, core: the observation, or None when that marker was not found.
    other_ids: ids of the dictionary seen that are neither marker (sorted).
    duplicate_ids: wanted ids seen more than once (reported as not found).
    rejected_candidates: square candidates that decoded to no marker of the
        dictionary (many with nothing found: a wrong dictionary, or blur).
    full_frame_search: the whole frame was searched (no windows, or a marker missed in them).
    """

    housing: MarkerObservation | None
    core: MarkerObservation | None
    other_ids: tuple[int, ...] = ()
    duplicate_ids: tuple[int, ...] = ()
    rejected_candidates: int = 0
    full_frame_search: bool = True

    def problem(self, layout: MarkerLayout) -> str | None:
        """A sentence on what is missing and the likely cause; None when both were found."""
        missing = [f'{name} marker (id {marker_id})'
                   for name, marker_id, found in (('housing', layout.housing_id, self.housing),
                                                  ('core', layout.core_id, self.core))
                   if found is None]
        if not missing:
            return None
        text = f'{" and ".join(missing)} of dictionary {layout.dictionary} not found'
        causes = []
        if self.duplicate_ids:
            causes.append(f'id {", ".join(map(str, self.duplicate_ids))} seen more than once')
        if self.other_ids:
            causes.append(f'other ids of the dictionary seen: {", ".join(map(str, self.other_ids))}')
        if self.rejected_candidates and not self.other_ids and self.housing is None and self.core is None:
            causes.append(f'{self.rejected_candidates} square candidates decoded to no marker of '
                          f'{layout.dictionary}: a wrong dictionary?')
        return text + (f' ({"; ".join(causes)})' if causes else '')


def detector_parameters(threshold_window: int | None = None) -> cv2.aruco.DetectorParameters:
    """OpenCV's defaults with sub-pixel corner refinement to 0.01 px; with threshold_window
    (odd, px), one adaptive-threshold window instead of OpenCV's three (3, 13, 23 px)."""
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    parameters.cornerRefinementMinAccuracy = 0.01
    parameters.cornerRefinementMaxIterations = 50
    if threshold_window is not None:
        parameters.adaptiveThreshWinSizeMin = parameters.adaptiveThreshWinSizeMax = threshold_window
    return parameters


def threshold_window(cell_px: float) -> int:
    """The adaptive-threshold window (odd px, 3..23) for marker cells of cell_px pixels."""
    return int(min(23, max(3, 2 * round((0.8 * cell_px - 1) / 2) + 1)))


class MarkerDetector:
    """Finds the layout's two markers in grayscale frames (uint8, 2-D).

    Searches, cheapest first, until a step finds something: (1) while both
    markers were found in the last frame, windows around them (search_margin
    marker sides on each side, moved by the last motion) with one threshold
    window fitted to the markers' cell size; (2) the whole frame with that
    window; (3) the whole frame with OpenCV's three windows (the first
    frame, whenever (2) finds neither marker, and every FULL_SEARCH_EVERY
    frames while one stays missing). OpenCV's defaults cost two to five
    times (2) at 640x240. A marker missed by (1) sends the frame
    to (2), so a window never hides a marker that moved away from it; an id
    seen twice is reported not found, which only a whole-frame search can see.

    search_margin: window size in marker sides on each side; 0 skips step 1.
    """

    def __init__(self, layout: MarkerLayout | None = None, *,
                 search_margin: float = DEFAULT_SEARCH_MARGIN):
        if not (math.isfinite(search_margin) and 0.0 <= search_margin <= 10.0):
            raise ValueError(f'search_margin must be in [0, 10] marker sides, got {search_margin!r}')
        self.layout = layout or MarkerLayout()
        self.search_margin = float(search_margin)
        self._dictionary = predefined_dictionary(self.layout.dictionary)
        self._cells = self._dictionary.markerSize + 2
        self._default_detector = cv2.aruco.ArucoDetector(self._dictionary, detector_parameters())
        self._fitted: tuple[int, cv2.aruco.ArucoDetector] | None = None
        self._wanted = (self.layout.housing_id, self.layout.core_id)
        self._last: dict[int, np.ndarray] = {}
        self._motion: dict[int, np.ndarray] = {}
        self._frames_missing = 0

    def reset(self) -> None:
        """Forget the last positions and marker size (the next frame is searched whole)."""
        self._last.clear()
        self._motion.clear()
        self._fitted = None
        self._frames_missing = 0

    def detect(self, gray: np.ndarray) -> FrameDetection:
        """The two markers in this frame (see FrameDetection)."""
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f'detect needs a 2-D uint8 grayscale image, got {gray.ndim}-D {gray.dtype}')
        windows = self._windows(gray.shape)
        result = None
        if windows and self._fitted is not None:
            result = self._search_windows(gray, windows, self._fitted[1])
            if any(len(result[0].get(m, ())) != 1 for m in self._wanted):
                result = None
        full_frame = result is None
        if result is None and self._fitted is not None:
            result = self._search(gray, (0, 0), self._fitted[1])
            found_any = any(m in result[0] for m in self._wanted)
            recheck = self._frames_missing > 0 and self._frames_missing % FULL_SEARCH_EVERY == 0
            if not found_any or (recheck and not all(len(result[0].get(m, ())) == 1 for m in self._wanted)):
                result = None
        if result is None:
            result = self._search(gray, (0, 0), self._default_detector)
        found, others, rejected = result
        duplicates = tuple(sorted(m for m in self._wanted if len(found.get(m, ())) > 1))
        ids = [m for m in self._wanted if len(found.get(m, ())) == 1]
        observations = {}
        if ids:
            corners = np.stack([found[m][0] for m in ids])
            edges = edge_points(gray, corners, self._cells)
            outlines = outline_from_edges(edges, corners)
            for k, marker_id in enumerate(ids):
                outline = outlines[k] if np.isfinite(outlines[k]).all() else None
                observations[marker_id] = MarkerObservation(marker_id, corners[k], edges[k], outline)
        self._remember(observations)
        return FrameDetection(
            housing=observations.get(self.layout.housing_id),
            core=observations.get(self.layout.core_id),
            other_ids=tuple(sorted(others)), duplicate_ids=duplicates,
            rejected_candidates=rejected, full_frame_search=full_frame)

    def _search(self, image: np.ndarray, offset: tuple[int, int], detector: cv2.aruco.ArucoDetector):
        padded = cv2.copyMakeBorder(image, BORDER_PAD, BORDER_PAD, BORDER_PAD, BORDER_PAD, cv2.BORDER_REPLICATE)
        corners, ids, rejected = detector.detectMarkers(padded)
        found: dict[int, list[np.ndarray]] = {}
        others: set[int] = set()
        if ids is not None:
            shift = np.asarray(offset, dtype=np.float64) - BORDER_PAD
            for marker_corners, raw_id in zip(corners, ids.ravel(), strict=True):
                marker_id = int(raw_id)
                if marker_id in self._wanted:
                    found.setdefault(marker_id, []).append(
                        marker_corners.reshape(4, 2).astype(np.float64) + shift)
                else:
                    others.add(marker_id)
        return found, others, len(rejected)

    def _search_windows(self, gray, windows, detector):
        found: dict[int, list[np.ndarray]] = {}
        others: set[int] = set()
        rejected = 0
        for x0, y0, x1, y1 in windows:
            window_found, window_others, window_rejected = self._search(gray[y0:y1, x0:x1], (x0, y0), detector)
            for marker_id, corners in window_found.items():
                found.setdefault(marker_id, []).extend(corners)
            others |= window_others
            rejected += window_rejected
        return {m: _distinct(corners) for m, corners in found.items()}, others, rejected

    def _windows(self, shape: tuple[int, ...]) -> list[tuple[int, int, int, int]]:
        """Search windows (x0, y0, x1, y1) around the markers found in the last frame, merged
        where they overlap; none while a marker has no last position or search_margin is 0."""
        if self.search_margin == 0.0 or any(m not in self._last for m in self._wanted):
            return []
        height, width = shape
        boxes = []
        for marker_id in self._wanted:
            predicted = self._last[marker_id] + self._motion[marker_id]
            margin = self.search_margin * quadrilateral_side(predicted)
            low = np.floor(predicted.min(axis=0) - margin)
            high = np.ceil(predicted.max(axis=0) + margin) + 1
            boxes.append([max(0, int(low[0])), max(0, int(low[1])),
                          min(width, int(high[0])), min(height, int(high[1]))])
        (a, b) = boxes
        if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
            return [(min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))]
        return [(box[0], box[1], box[2], box[3]) for box in boxes if box[2] > box[0] and box[3] > box[1]]

    def _remember(self, observations: dict[int, MarkerObservation]) -> None:
        self._frames_missing = 0 if len(observations) == len(self._wanted) else self._frames_missing + 1
        for marker_id in self._wanted:
            observation = observations.get(marker_id)
            if observation is None:
                self._last.pop(marker_id, None)
                self._motion.pop(marker_id, None)
                continue
            previous = self._last.get(marker_id)
            self._motion[marker_id] = observation.corners - (observation.corners if previous is None else previous)
            self._last[marker_id] = observation.corners
        if observations:
            cell = min(quadrilateral_side(o.corners) for o in observations.values()) / self._cells
            window = threshold_window(cell)
            if self._fitted is None or self._fitted[0] != window:
                self._fitted = (window, cv2.aruco.ArucoDetector(self._dictionary, detector_parameters(window)))


def _distinct(corner_sets: list[np.ndarray]) -> list[np.ndarray]:
    """Drop repeats of one marker found in two overlapping windows (corners within 1 px)."""
    kept: list[np.ndarray] = []
    for corners in corner_sets:
        if not any(np.max(np.abs(corners - other)) < 1.0 for other in kept):
            kept.append(corners)
    return kept


def find_dictionaries(gray: np.ndarray) -> dict[str, tuple[int, ...]]:
    """Predefined dictionaries whose markers appear in the frame, with the ids seen.

    For the diagnostic of a frame in which the configured dictionary finds
    nothing; slow (one search per dictionary, ~20), not for every frame.
    Dictionaries that contain another one's codes (4X4_50 in 4X4_100...)
    appear together; the smallest that holds the ids is the one to choose.
    """
    seen: dict[str, tuple[int, ...]] = {}
    for name in dictionary_names():
        detector = cv2.aruco.ArucoDetector(predefined_dictionary(name), cv2.aruco.DetectorParameters())
        _, ids, _ = detector.detectMarkers(gray)
        if ids is not None and len(ids):
            seen[name] = tuple(sorted({int(i) for i in ids.ravel()}))
    return seen
