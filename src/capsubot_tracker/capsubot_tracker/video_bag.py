"""`capsubot track VIDEO --out BAG`: a video of a run to a rosbag2 MCAP bag of capsubot/tracking
(no rclpy).

    report = track_video(TrackVideoJob('run.mp4', 'run_tracked', run='run1', start_time=12.5),
                         TrackerConfig(rail_calibration=load_rail_calibration('rail.yaml')))

Each frame in which both markers are measured gives one capsubot/tracking message
(capsubot_msgs/Tracking, the samples QoS recorded as the live tracker offers it), stamped and
logged at the frame's time plus `start_time`; frames with one marker or none give none, as
tracker_node does. Frame times come from the container, or from `fps` (frame k at k / fps).

A video alone has no schedules, which `capsubot analyze` and `capsubot identify BAG`
cut a run into stretches by: `run` names the bag `capsubot up --record` made of the same run
and `start_time` the time of that recording (s, its clock) at which the video's first frame
was exposed. Every message of the run is copied into the new bag except its own tracking
(the tracked positions replace it), so the new bag reads as the run's would have with a live
tracker.

Decoding and tracking run in two threads (OpenCV releases the GIL in both), so a 640x480
video tracks at about the speed of the slower of the two. `csv` writes one row per frame
(positions empty where not measured, and what was missing); `preview` an annotated PNG strip
of frames spread over the video, or an annotated video (.mp4, .avi) of every frame.
"""
from __future__ import annotations

import csv
import dataclasses
import heapq
import pathlib
import queue
import threading
import time
import types
from collections.abc import Iterator

import cv2
import numpy as np

from capsubot_bag import rosbag2
from capsubot_common import names, topics
from capsubot_sim.sample_encoding import TRACKING_FIELDS, HeaderedEncoder

from .annotation import PreviewStrip, annotate
from .detection import find_dictionaries
from .health import TrackerStatistics
from .pipeline import MarkerTracker, TrackedFrame, TrackerConfig
from .video import VideoFrame, VideoSource

TRACKING_TYPE = 'capsubot_msgs/msg/Tracking'
PREVIEW_VIDEO_CODECS = {'.mp4': 'mp4v', '.avi': 'MJPG'}
PREVIEW_SUFFIXES = ('.png', *PREVIEW_VIDEO_CODECS)
#: Decoded frames waiting for the tracker (bounds the memory the decoder runs ahead with).
DECODED_QUEUE = 64
_END = object()


class TrackVideoError(RuntimeError):
    """The video cannot be tracked into a bag; the message says why (nothing was written)."""


@dataclasses.dataclass(frozen=True)
class TrackVideoJob:
    """What to track and where to write it (see the module docstring).

    video: the file; out: the bag directory to create; fps: frame rate to time frames by
    (None: the container's times); csv, preview: optional outputs; run: a recorded bag of the
    same run to merge with; start_time: the run's time (s) of the first frame; namespace: the
    robot's (the topic is NS/capsubot/tracking); frame_id: the messages' header frame_id.
    """

    video: str
    out: str
    fps: float | None = None
    csv: str | None = None
    preview: str | None = None
    run: str | None = None
    start_time: float = 0.0
    namespace: str = names.ROOT
    frame_id: str = 'rail'
    progress: bool = True

    def __post_init__(self) -> None:
        if not (self.start_time >= 0.0 and np.isfinite(self.start_time)):
            raise ValueError(f'start_time must be a time >= 0 s, got {self.start_time!r}')
        if self.preview is not None and pathlib.Path(self.preview).suffix.lower() not in PREVIEW_SUFFIXES:
            raise ValueError(f'preview {self.preview}: the file must end in {", ".join(PREVIEW_SUFFIXES)}')


@dataclasses.dataclass
class TrackVideoReport:
    """What tracking a video gave: counts, the tracker's statistics, problems, files written."""

    video: str
    bag: str
    frames: int
    frames_declared: int | None
    positions: int
    statistics: TrackerStatistics
    copied: int
    replaced: int
    problems: list[str]
    truncated: bool
    files: list[str]
    seconds: float

    def summary(self) -> str:
        stats = self.statistics
        lines = [f'{self.video}: {self.frames} frames, {self.positions} with both markers '
                 f'(housing found in {stats.housing_found}, core in {stats.core_found}) -> '
                 f'{self.bag} ({self.positions} capsubot/tracking messages'
                 + (f', {self.copied} messages of the run copied' if self.copied else '')
                 + (f', its {self.replaced} tracking messages replaced' if self.replaced else '') + ')',
                 f'scale {stats.metres_per_pixel * 1e3:.5f} mm/px' if stats.metres_per_pixel else 'no scale',
                 f'{self.frames / self.seconds:.0f} frames/s ({self.seconds:.1f} s)' if self.seconds > 0 else '']
        lines += [f'written: {path}' for path in self.files]
        lines += [f'warning: {problem}' for problem in self.problems]
        return '\n'.join(line for line in lines if line)


def track_video(job: TrackVideoJob, config: TrackerConfig) -> TrackVideoReport:
    """Track `job.video` into the bag `job.out` (module docstring); TrackVideoError, VideoError
    or BagError when nothing could be written, with the reason."""
    started = time.perf_counter()
    out = pathlib.Path(job.out)
    if out.exists():
        raise TrackVideoError(f'output {out} already exists; choose a new bag name')
    run_topics = rosbag2.read_topics(job.run) if job.run else []
    tracking_topic = names.qualify(names.TRACKING, job.namespace)
    source = VideoSource(job.video, fps=job.fps)
    frames_declared = source.report.frames_declared
    offset_ns = round(job.start_time * 1e9)
    tracker = MarkerTracker(config)
    stamps: list[int] = []
    housing: list[float] = []
    core: list[float] = []
    rows: list[list] = []
    blank: np.ndarray | None = None
    last_problem = ''
    preview = _Preview(job.preview, frames_declared, source.fps)
    try:
        for frame in _decoded(source, job.progress, frames_declared):
            stamp_ns = frame.stamp_ns + offset_ns
            result = tracker.process(frame.gray, stamp_ns)
            if result.housing is not None and result.core is not None:
                stamps.append(stamp_ns)
                housing.append(result.housing)
                core.append(result.core)
            elif result.problem:
                last_problem = result.problem
                if result.detection is not None and result.detection.housing is None \
                        and result.detection.core is None:
                    blank = frame.gray
            if job.csv:
                rows.append([frame.index, f'{stamp_ns * 1e-9:.9f}', _cell(result.housing), _cell(result.core),
                             result.problem or ''])
            preview.add(frame, result, tracker, stamp_ns)
    finally:
        source.close()
        preview.close()
    problems = source.report.problems()
    if not stamps:
        preview.discard()
        hint = ''
        if blank is not None:
            seen = {name: ids for name, ids in find_dictionaries(blank).items()
                    if name != config.layout.dictionary.upper()}
            hint = ''.join(f'; markers of {name} (ids {", ".join(map(str, ids))}) are in view'
                           for name, ids in sorted(seen.items()))
        raise TrackVideoError(f'{job.video}: no frame of {source.report.frames_read} showed both markers, '
                              f'nothing written (last: {last_problem or "no problem reported"}{hint})'
                              + ''.join(f'; {p}' for p in problems))
    files = [str(out)]
    copied, replaced = _write_bag(out, job, tracking_topic, run_topics, np.array(stamps, dtype=np.int64),
                                  np.array(housing), np.array(core))
    if job.csv:
        _write_csv(job.csv, rows)
        files.append(job.csv)
    if job.preview:
        preview.write()
        files.append(job.preview)
    return TrackVideoReport(
        video=job.video, bag=str(out), frames=source.report.frames_read, frames_declared=frames_declared,
        positions=len(stamps), statistics=tracker.statistics(), copied=copied, replaced=replaced,
        problems=problems, truncated=source.report.truncated, files=files,
        seconds=time.perf_counter() - started)


def _cell(value: float | None) -> str:
    return '' if value is None else f'{value:.9g}'


def _decoded(source: VideoSource, progress: bool, total: int | None) -> Iterator[VideoFrame]:
    """The source's frames, decoded in a thread of their own, with a progress bar."""
    from tqdm import tqdm

    handed: queue.Queue = queue.Queue(maxsize=DECODED_QUEUE)
    stop = threading.Event()

    def hand_over(item) -> bool:
        while not stop.is_set():
            try:
                handed.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def decode() -> None:
        try:
            for frame in source.frames():
                if not hand_over(frame):
                    return
            hand_over(_END)
        except BaseException as error:  # handed to the tracking thread, raised there
            hand_over(error)

    decoder = threading.Thread(target=decode, name='decoder', daemon=True)
    decoder.start()
    try:
        with tqdm(total=total, unit='frame', disable=not progress, desc=pathlib.Path(source.name).name,
                  leave=False) as bar:
            while True:
                item = handed.get()
                if item is _END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
                bar.update()
    finally:
        stop.set()
        decoder.join(timeout=5.0)


class _Preview:
    """The --preview output: a PNG strip, an annotated video, or nothing."""

    def __init__(self, path: str | None, frame_count: int | None, fps: float | None):
        self.path = path
        self.fps = fps or 30.0
        suffix = pathlib.Path(path).suffix.lower() if path else ''
        self.strip = PreviewStrip(frame_count, fps) if suffix == '.png' else None
        self.codec = PREVIEW_VIDEO_CODECS.get(suffix)
        self._writer: cv2.VideoWriter | None = None

    def add(self, frame: VideoFrame, result: TrackedFrame, tracker: MarkerTracker, stamp_ns: int) -> None:
        if self.strip is not None and self.strip.wants(frame.index):
            self.strip.add(frame.index, annotate(frame.gray, result, tracker.axis, stamp_ns * 1e-9))
        elif self.codec is not None:
            image = annotate(frame.gray, result, tracker.axis, stamp_ns * 1e-9)
            if self._writer is None:
                self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*self.codec),
                                               self.fps, (image.shape[1], image.shape[0]))
                if not self._writer.isOpened():
                    raise OSError(f'cannot write the preview video {self.path} ({self.codec})')
            self._writer.write(image)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()

    def discard(self) -> None:
        if self._writer is not None and self.path:
            pathlib.Path(self.path).unlink(missing_ok=True)

    def write(self) -> None:
        if self.strip is not None and self.path:
            self.strip.write(self.path)


def _write_csv(path: str, rows: list[list]) -> None:
    with open(path, 'w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(['frame', 'time_s', 'housing_m', 'core_m', 'problem'])
        writer.writerows(rows)


def _write_bag(out: pathlib.Path, job: TrackVideoJob, tracking_topic: str, run_topics, stamps: np.ndarray,
               housing: np.ndarray, core: np.ndarray) -> tuple[int, int]:
    """The bag: the run's messages but its tracking, and the tracked positions, in log-time
    order; (messages copied, run tracking messages replaced)."""
    encoder = HeaderedEncoder(job.frame_id, TRACKING_FIELDS)
    encoded = encoder.encode(types.SimpleNamespace(time_ns=stamps, housing=housing, core=core))
    tracked = ((int(stamp), tracking_topic, data) for stamp, data in zip(stamps, encoded, strict=True))
    definitions = rosbag2.message_definitions(job.run) if job.run else {}
    replaced = 0
    copied = 0
    profile = topics.TRACKING.qos
    with rosbag2.BagWriter(out) as writer:
        writer.custom_data = {'tracked_from_video': str(job.video),
                              'video_start_time_s': f'{job.start_time:.9f}',
                              'video_frame_times': f'{job.fps:g} fps' if job.fps else 'container'}
        if job.run:
            writer.custom_data['run'] = str(job.run)
        for topic in run_topics:
            if topic.name != tracking_topic:
                writer.add_topic(topic, definitions.get(topic.type))
        writer.add_topic(rosbag2.TopicMetadata(tracking_topic, TRACKING_TYPE, [rosbag2.qos_profile(
            depth=profile.depth, reliability=profile.reliability, durability=profile.durability)]))
        run_messages = ((message.log_time, message.topic, message)
                        for message in (rosbag2.read_messages(job.run) if job.run else ()))
        for log_time, topic, item in heapq.merge(run_messages, tracked, key=lambda entry: entry[0]):
            if isinstance(item, rosbag2.BagMessage):
                if topic == tracking_topic:
                    replaced += 1
                    continue
                writer.write(topic, item.data, log_time, item.publish_time)
                copied += 1
            else:
                assert isinstance(item, bytes)
                writer.write(topic, item, log_time)
    return copied, replaced
