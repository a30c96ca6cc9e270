"""What tracker_node does with a stream of frames, without ROS: decode, track, count, report.

    session = TrackingSession(config, source='/image_raw')
    result = session.message_frame(data, encoding, width, height, step, big_endian,
                                   stamp_ns, received_ns)
    if session.publishable(result):
        publish(result.stamp_ns, result.housing, result.core)
    status = session.status(now_ns)     # level, message, values for /diagnostics

A frame gives a position message only when both markers were measured (the
Tracking message holds both; a frame with one marker gives none, never a
zero, a NaN or a held value). Frames whose bytes cannot be read (unknown
encoding, a size that does not fit the data) are counted as unreadable;
frames the tracker refuses (stamp not after the previous one, another size)
as refused. A stream whose stamps stay before the last accepted one for
STREAM_RESTART_FRAMES frames in a row is taken for a new stream (the camera
driver restarted, a bag replayed in a loop): the tracker starts it afresh
and says so, instead of refusing every frame from then on.

`processed_until_ns` is the latest stamp of a frame handled (published or
not), so the node can say "every frame up to t is processed".

Times: stamps (ns) are the frames' own clock; `received_ns` and `now_ns` are
a steady clock of the caller's (time.monotonic_ns), for "no frame for 3 s".
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .calibration_files import CameraCalibration
from .detection import find_dictionaries
from .image_encodings import image_to_gray
from .pipeline import MarkerTracker, TrackedFrame, TrackerConfig

STREAM_RESTART_FRAMES = 30
#: s without a frame before the status says so.
NO_FRAME_WARNING = 2.0
#: s between searches of the other dictionaries while they keep finding the same.
DICTIONARY_CHECK_INTERVAL = 10.0

OK, WARN, ERROR = 'ok', 'warn', 'error'


@dataclasses.dataclass(frozen=True)
class SessionStatus:
    """One status for /diagnostics: level (OK, WARN, ERROR), a sentence, key-value facts (SI)."""

    level: str
    message: str
    values: dict[str, str]


@dataclasses.dataclass
class _Counts:
    """The counters a status compares with the previous status's."""

    frames: int = 0
    unreadable: int = 0
    refused: int = 0
    restarts: int = 0
    any_marker: int = 0
    waiting: int = 0


def _text(value: float | None, scale: float = 1.0, digits: int = 6) -> str:
    return '' if value is None else f'{value * scale:.{digits}g}'


class TrackingSession:
    """A MarkerTracker fed from one source, with the counters and the status of the node.

    config: the tracker's configuration; source: what the frames come from (for the
    status). wait_for_camera_info: frames are counted but not tracked until
    `camera_info()` gave the lens (or said there is none).
    """

    def __init__(self, config: TrackerConfig, source: str, *, wait_for_camera_info: bool = False,
                 now_ns: int | None = None):
        self.config = config
        self.source = source
        self.tracker = MarkerTracker(config)
        self.lens = 'file' if config.camera_calibration is not None else 'none'
        self.waiting_for_camera_info = wait_for_camera_info
        self.published = 0
        self.processed_until_ns: int | None = None
        self.source_problem = ''
        self.source_ended = ''
        self._counts = _Counts()
        self._reported = _Counts()
        self._refused_in_a_row = 0
        self._last_problem = ''
        self._last_unreadable = ''
        self._last_refusal = ''
        self._started_ns = time.monotonic_ns() if now_ns is None else now_ns
        self._last_frame_ns: int | None = None
        self._blank_frame: np.ndarray | None = None
        self._dictionary_hint = ''
        self._dictionary_checked_ns: int | None = None
        self._camera_info_note = ''

    # --- frames --------------------------------------------------------------
    def message_frame(self, data, encoding: str, width: int, height: int, step: int, is_bigendian: bool,
                      stamp_ns: int, received_ns: int) -> TrackedFrame | None:
        """A sensor_msgs/Image's fields: the tracked frame, None when its bytes are unreadable
        (or the lens is still awaited)."""
        started_ns = time.perf_counter_ns()
        try:
            gray = image_to_gray(data, encoding, width, height, step, is_bigendian)
        except ValueError as error:  # UnsupportedEncodingError included
            self._frame_seen(stamp_ns, received_ns)
            self._counts.unreadable += 1
            self._last_unreadable = str(error)
            return None
        return self.frame(gray, stamp_ns, received_ns, started_ns=started_ns)

    def frame(self, gray: np.ndarray, stamp_ns: int, received_ns: int, *,
              started_ns: int | None = None) -> TrackedFrame | None:
        """A grayscale frame (2-D uint8) with its exposure stamp: the tracked frame, None while
        the lens is awaited."""
        self._frame_seen(stamp_ns, received_ns)
        if self.waiting_for_camera_info:
            self._counts.waiting += 1
            return None
        result = self.tracker.process(gray, stamp_ns, started_ns=started_ns)
        if result.detection is None and self._stamp_went_back(stamp_ns):
            self._refused_in_a_row += 1
            if self._refused_in_a_row >= STREAM_RESTART_FRAMES:
                self.tracker.restart()
                self._counts.restarts += 1
                self._refused_in_a_row = 0
                self.processed_until_ns = stamp_ns
                result = self.tracker.process(gray, stamp_ns, started_ns=started_ns)
        else:
            self._refused_in_a_row = 0
        if result.detection is None:
            self._counts.refused += 1
            self._last_refusal = result.problem or ''
        else:
            if result.detection.housing is not None or result.detection.core is not None:
                self._counts.any_marker += 1
            else:
                self._blank_frame = gray
            if result.problem:
                self._last_problem = result.problem
        return result

    @staticmethod
    def publishable(result: TrackedFrame | None) -> bool:
        """True when the frame measured both markers (a Tracking message holds both)."""
        return result is not None and result.housing is not None and result.core is not None

    def _frame_seen(self, stamp_ns: int, received_ns: int) -> None:
        self._counts.frames += 1
        self._last_frame_ns = received_ns
        if self.processed_until_ns is None or stamp_ns > self.processed_until_ns:
            self.processed_until_ns = stamp_ns

    def _stamp_went_back(self, stamp_ns: int) -> bool:
        return self.processed_until_ns is not None and stamp_ns < self.processed_until_ns

    # --- the lens from camera_info -------------------------------------------
    def camera_info(self, calibration: CameraCalibration | None, problem: str = '') -> None:
        """The first camera_info: its lens (None: an uncalibrated camera, no correction), or
        the problem that makes it unusable (then the frames are tracked without a lens)."""
        if not self.waiting_for_camera_info:
            return
        self.waiting_for_camera_info = False
        if problem:
            self.lens = 'none'
            self._camera_info_note = f'camera_info unusable, tracking without lens correction: {problem}'
        elif calibration is None:
            self.lens = 'none (camera_info has no calibration)'
        else:
            self.lens = 'camera_info'
            self.config = dataclasses.replace(self.config, camera_calibration=calibration)
            self.tracker = MarkerTracker(self.config)

    # --- status ----------------------------------------------------------------
    def end_of_source(self, problems: list[str], frames: int) -> None:
        """The source delivered its last frame (a file's end, a device that stopped); problems:
        what was wrong with it (truncated, refused times), empty when nothing was."""
        if problems:
            self.source_problem = '; '.join(problems)
        else:
            self.source_ended = f'{self.source} ended after {frames} frames'

    def fail_source(self, problem: str) -> None:
        """The source cannot deliver frames (a device that stopped, a decoding error)."""
        self.source_problem = problem

    def status(self, now_ns: int) -> SessionStatus:
        """The status since the previous call (its counts are the changes since then)."""
        statistics = self.tracker.statistics()
        counts, before = self._counts, self._reported
        self._reported = dataclasses.replace(counts)
        errors, warnings = [], []
        if self.source_problem:
            errors.append(self.source_problem)
        if self._camera_info_note:
            warnings.append(self._camera_info_note)
        if self.waiting_for_camera_info:
            warnings.append(f'waiting for camera_info ({counts.waiting} frames not tracked yet)')
        if not self.source_ended and not self.source_problem:
            if self._last_frame_ns is None:
                if now_ns - self._started_ns > NO_FRAME_WARNING * 1e9:
                    warnings.append(f'no frame from {self.source} yet')
            elif now_ns - self._last_frame_ns > NO_FRAME_WARNING * 1e9:
                warnings.append(f'no frame from {self.source} for '
                                f'{(now_ns - self._last_frame_ns) * 1e-9:.1f} s')
        if counts.unreadable > before.unreadable:
            warnings.append(f'{counts.unreadable - before.unreadable} frames unreadable: '
                            f'{self._last_unreadable}')
        if counts.refused > before.refused:
            warnings.append(f'{counts.refused - before.refused} frames refused: {self._last_refusal}')
        if counts.restarts > before.restarts:
            warnings.append(f'stamps went back for {STREAM_RESTART_FRAMES} frames in a row: '
                            'tracking a new stream from there')
        tracked = (counts.frames - counts.unreadable - counts.refused - counts.waiting) - (
            before.frames - before.unreadable - before.refused - before.waiting)
        if tracked > 0 and counts.any_marker == before.any_marker:
            warnings.append(f'no marker found in {tracked} frames: {self._last_problem}'
                            + self._dictionary_check(now_ns))
        elif statistics.rate_ok is False:
            warnings.append(statistics.rate_message()
                            + (f'; last: {self._last_problem}' if self._last_problem else ''))
        level = ERROR if errors else WARN if warnings else OK
        message = '; '.join(errors + warnings) or self.source_ended or statistics.rate_message()
        if self.source_ended and (errors or warnings):
            message = f'{self.source_ended}; {message}'
        return SessionStatus(level, message, self._values(statistics))

    def _dictionary_check(self, now_ns: int) -> str:
        """Which other dictionary the latest frame without markers shows markers of, as a clause
        for the status. Slow (a search per dictionary): once a status while none is found, then
        every DICTIONARY_CHECK_INTERVAL s while the answer stands."""
        due = (not self._dictionary_hint or self._dictionary_checked_ns is None
               or now_ns - self._dictionary_checked_ns >= DICTIONARY_CHECK_INTERVAL * 1e9)
        if due and self._blank_frame is not None:
            self._dictionary_checked_ns = now_ns
            seen = find_dictionaries(self._blank_frame)
            self._blank_frame = None
            wanted = self.config.layout.dictionary.upper()
            others = {name: ids for name, ids in seen.items() if name != wanted}
            self._dictionary_hint = ('; markers of another dictionary are in view: ' + ', '.join(
                f'{name} (ids {", ".join(map(str, ids))})' for name, ids in sorted(others.items()))
                + ' (set dictionary)') if others else ''
        return self._dictionary_hint

    def _values(self, statistics) -> dict[str, str]:
        counts = self._counts
        axis = self.tracker.axis
        return {
            'source': self.source,
            'frames': str(counts.frames),
            'positions_published': str(self.published),
            'frames_unreadable': str(counts.unreadable),
            'frames_refused': str(counts.refused),
            'frames_dropped': str(statistics.dropped_frames),
            'housing_found': str(statistics.housing_found),
            'core_found': str(statistics.core_found),
            'frame_rate_hz': _text(statistics.frame_rate),
            'tracking_rate_hz': _text(statistics.tracking_rate),
            'minimum_tracking_rate_hz': _text(statistics.minimum_rate),
            'housing_found_fraction': _text(statistics.housing_fraction, digits=4),
            'core_found_fraction': _text(statistics.core_fraction, digits=4),
            'latency_p50_s': _text(statistics.latency_p50, digits=3),
            'latency_p99_s': _text(statistics.latency_p99, digits=3),
            'latency_max_s': _text(statistics.latency_max, digits=3),
            'metres_per_pixel': _text(statistics.metres_per_pixel, digits=7),
            'scale_from': 'rail calibration' if self.config.rail_calibration else 'marker side',
            'rail_axis': ('not known yet' if axis is None else
                          f'direction ({axis.direction[0]:.5f}, {axis.direction[1]:.5f})'),
            'lens': self.lens,
            'processed_until_s': '' if self.processed_until_ns is None else f'{self.processed_until_ns * 1e-9:.9f}',
            'last_problem': self._last_problem,
        }
