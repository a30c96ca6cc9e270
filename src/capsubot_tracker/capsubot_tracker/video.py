"""Frames from a video file (mp4, avi, mkv...) or a camera device, through cv2.VideoCapture.

    with VideoSource('run.mp4') as video:          # or fps=240.0, or '/dev/video0'
        for frame in video.frames():               # VideoFrame(index, stamp_ns, gray)
            ...
        video.report.problems()                    # truncation, refused times

Frame times: a file's from its container (CAP_PROP_POS_MSEC of each frame,
from 0 at the first frame) unless `fps` is given (frame k at k / fps); a
device's from `clock` (ns) when each frame is grabbed. A frame whose time
is not after the previous frame's is skipped and counted, never re-stamped.
A file that cannot be opened or decodes no frame raises `VideoError`; one
that ends before the frame count its container declares is reported as
truncated (`VideoReadReport`), with the frames before the damage kept.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import re
import time
from collections.abc import Callable, Iterator
from fractions import Fraction
from typing import Any

import cv2
import numpy as np

_DEVICE = re.compile(r'^(/dev/video\d+|\d+)$')
#: Frames kept of the indexes of refused times (for the report).
_LISTED = 10


class VideoError(RuntimeError):
    """A video that cannot be read; the message names it and says what is wrong."""


@dataclasses.dataclass(frozen=True)
class VideoFrame:
    """index: frame number in the source (from 0); stamp_ns: its time (ns); gray: 2-D uint8."""

    index: int
    stamp_ns: int
    gray: np.ndarray


@dataclasses.dataclass
class VideoReadReport:
    """What reading a source found.

    frames_read: frames decoded; frames_declared: the container's frame count (None: unknown,
    a device); refused_times: frames skipped because their time was not after the previous
    frame's (their indexes: refused_indexes, the first few); time_source: 'container', 'fps'
    or 'clock'; finished: the source was read to its end.
    """

    name: str
    time_source: str
    frames_declared: int | None
    frames_read: int = 0
    refused_times: int = 0
    refused_indexes: list[int] = dataclasses.field(default_factory=list)
    finished: bool = False

    @property
    def truncated(self) -> bool:
        """Ended before the container's declared frame count (by more than one frame)."""
        return self.finished and self.frames_declared is not None and self.frames_read < self.frames_declared - 1

    def problems(self) -> list[str]:
        """A sentence for each thing wrong with what was read (empty when nothing is)."""
        problems = []
        if self.truncated:
            problems.append(f'{self.name}: truncated or damaged: decoding stopped after {self.frames_read} '
                            f'of the {self.frames_declared} frames its container declares')
        if self.refused_times:
            hint = ' (give the frame rate to time frames by their number)' if self.time_source == 'container' else ''
            problems.append(f'{self.name}: {self.refused_times} frames skipped, their time not after the frame '
                            f'before (frames {", ".join(map(str, self.refused_indexes))}'
                            f'{", ..." if self.refused_times > len(self.refused_indexes) else ""}){hint}')
        return problems


class VideoSource:
    """A video file or camera device as grayscale frames with times (module docstring).

    source: a file path, '/dev/videoN' or a device number. fps: time a file's frames as
    index / fps (Hz) instead of the container's times; for a device, the frame rate asked of
    it. clock: time in ns for a device's frames (time.time_ns by default).
    """

    def __init__(self, source: str | int, *, fps: float | None = None,
                 clock: Callable[[], int] = time.time_ns):
        if fps is not None and not (math.isfinite(fps) and 0.0 < fps <= 100_000.0):
            raise ValueError(f'fps must be in (0, 100000] Hz, got {fps!r}')
        text = str(source)
        self.is_device = bool(_DEVICE.match(text))
        if self.is_device:
            capture = cv2.VideoCapture(int(text.removeprefix('/dev/video')), cv2.CAP_V4L2)
            if not capture.isOpened():
                raise VideoError(f'camera {text}: cannot open it (no such device, in use, or no permission)')
            if fps is not None:
                capture.set(cv2.CAP_PROP_FPS, fps)
        else:
            path = pathlib.Path(text)
            if not path.is_file():
                raise VideoError(f'video {text}: no such file')
            capture = cv2.VideoCapture(text, cv2.CAP_FFMPEG)
            if not capture.isOpened():
                raise VideoError(f'video {text}: cannot open it: not a video that FFmpeg can decode '
                                 '(corrupt, truncated before its index, or an unknown format)')
        self._init(capture, text, fps, clock)

    @classmethod
    def from_capture(cls, capture: Any, name: str, *, fps: float | None = None, is_device: bool = False,
                     clock: Callable[[], int] = time.time_ns) -> VideoSource:
        """Wrap an opened cv2.VideoCapture (or an object with its read/get/release)."""
        source = cls.__new__(cls)
        source.is_device = is_device
        source._init(capture, name, fps, clock)
        return source

    def _init(self, capture: Any, name: str, fps: float | None, clock: Callable[[], int]) -> None:
        self.name = name
        self._capture = capture
        self._clock = clock
        declared = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if not self.is_device else 0
        container_fps = float(capture.get(cv2.CAP_PROP_FPS))
        self.fps = fps if fps is not None else (container_fps if container_fps > 0 else None)
        self._fps_fraction = None if self.is_device or fps is None else Fraction(fps).limit_denominator(10**6)
        time_source = 'clock' if self.is_device else ('fps' if fps is not None else 'container')
        self.report = VideoReadReport(name=name, time_source=time_source,
                                      frames_declared=declared if declared > 0 else None)
        self.width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._capture.release()

    def frames(self) -> Iterator[VideoFrame]:
        """The frames in order, skipping (and counting) those whose time does not increase."""
        previous: int | None = None
        index = 0
        while True:
            grabbed, image = self._capture.read()
            if not grabbed or image is None:
                break
            stamp_ns = self._stamp(index)
            self.report.frames_read += 1
            if previous is not None and stamp_ns <= previous:
                self.report.refused_times += 1
                if len(self.report.refused_indexes) < _LISTED:
                    self.report.refused_indexes.append(index)
            else:
                previous = stamp_ns
                yield VideoFrame(index, stamp_ns, _to_gray(image))
            index += 1
        self.report.finished = True
        if self.report.frames_read == 0:
            raise VideoError(f'{self.name}: no frame could be decoded (corrupt, or an unsupported codec)')

    def _stamp(self, index: int) -> int:
        if self.is_device:
            return int(self._clock())
        if self._fps_fraction is not None:
            return index * 10**9 * self._fps_fraction.denominator // self._fps_fraction.numerator
        return round(float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) * 1e6)


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return image[:, :, 0]
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
