"""Frames annotated with what the tracker measured, as in the paper's Figs. 5-6 (no rclpy).

`annotate(gray, result, axis)` draws, on a colour copy of the frame, each marker's fitted
outline and centre (housing green, core magenta), the rail axis (yellow; from the rail
calibration or the motion, once known) and a line of text: the time, both positions in
millimetres, or what is missing. `PreviewStrip` keeps a few annotated frames spread over a
video and writes them one above the other as a PNG.
"""
from __future__ import annotations

import pathlib

import cv2
import numpy as np

from .geometry import RailAxis
from .pipeline import TrackedFrame

COLOURS = {'housing': (60, 200, 60), 'core': (220, 60, 220)}  # BGR
AXIS_COLOUR = (0, 215, 255)
TEXT_COLOUR = (255, 255, 255)
#: Frames in a preview strip.
STRIP_FRAMES = 6


def annotate(gray: np.ndarray, result: TrackedFrame, axis: RailAxis | None, time_s: float) -> np.ndarray:
    """A BGR copy of `gray` with the markers, the rail axis and the positions drawn on it."""
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    height, width = gray.shape
    if axis is not None:
        ends = axis.endpoints(width, height)
        if ends is not None:
            cv2.line(image, _point(ends[0]), _point(ends[1]), AXIS_COLOUR, 1, cv2.LINE_AA)
    detection = result.detection
    for name in ('housing', 'core'):
        observation = None if detection is None else getattr(detection, name)
        if observation is None:
            continue
        outline = observation.corners if observation.outline is None else observation.outline
        cv2.polylines(image, [np.round(outline * 16).astype(np.int32)], True, COLOURS[name], 1,
                      cv2.LINE_AA, shift=4)
        centre = _point(observation.centre)
        cv2.drawMarker(image, centre, COLOURS[name], cv2.MARKER_CROSS, 9, 1, cv2.LINE_AA)
    words = [f't {time_s:.3f} s']
    for name in ('housing', 'core'):
        position = getattr(result, name)
        words.append(f'{name} {1000 * position:+.2f} mm' if position is not None else f'{name} not measured')
    scale = max(0.35, min(1.0, width / 1400))
    (_, text_height), baseline = cv2.getTextSize('t', cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    band = text_height + baseline + 8
    image[:band] = image[:band] // 3  # a dark band under the text
    cv2.putText(image, '   '.join(words), (6, band - baseline - 4), cv2.FONT_HERSHEY_SIMPLEX, scale,
                TEXT_COLOUR, 1, cv2.LINE_AA)
    return image


def _point(xy: np.ndarray) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


class PreviewStrip:
    """Annotated frames at STRIP_FRAMES indexes spread over `frame_count` frames (or, when the
    count is unknown, one a second at `fps`), written as one PNG."""

    def __init__(self, frame_count: int | None, fps: float | None):
        if frame_count:
            count = min(STRIP_FRAMES, frame_count)
            self.indexes = {round(k * (frame_count - 1) / max(1, count - 1)) for k in range(count)}
        else:
            every = max(1, round(fps or 1.0))
            self.indexes = {k * every for k in range(STRIP_FRAMES)}
        self._frames: list[tuple[int, np.ndarray]] = []

    def wants(self, index: int) -> bool:
        return index in self.indexes

    def add(self, index: int, image: np.ndarray) -> None:
        self._frames.append((index, image))

    def write(self, path: pathlib.Path | str) -> None:
        if not self._frames:
            raise ValueError('no frame for the preview strip')
        images = [image for _, image in sorted(self._frames, key=lambda item: item[0])]
        separator = np.full((4, images[0].shape[1], 3), 255, np.uint8)
        rows = [part for image in images for part in (image, separator)][:-1]
        if not cv2.imwrite(str(path), np.vstack(rows)):
            raise OSError(f'cannot write the preview {path}')
