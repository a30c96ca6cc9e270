"""Benchmark: the marker tracker, image_raw bytes -> rail positions, against OpenCV's detector alone.

Frames: a simulated run (the exact model at T = 60 ms, tau = 0.7 from rest,
then tau = 0.3 back for the second half, so the robot stays in view) filmed
by the simulated camera (capsubot_tracker.rendering) at 640x240 mono, 240
fps, 0.2 mm per pixel, 1 ms exposure (motion blur), sensor noise 2.5
grey levels, a lighting step to 55 % at 3 s and the core marker covered for
0.5 s from 1.5 s. Rendered before any timing; each frame is handed over as
the bytes of a mono8 sensor_msgs/Image (a yuv422 variant too).

Timed per frame on one core (process pinned to one CPU, OpenCV on one
thread), from the message's bytes to the positions (image_to_gray +
MarkerTracker.process), both by the wall clock and by this thread's CPU
time: on a shared machine the wall clock also counts other processes'
turns on the CPU, the CPU time is what the tracker itself costs. Modes:
- pipeline: rail calibration (the recommended set-up);
- pipeline, marker scale: the scale from the markers' printed side and the
  axis from the motion (adds the running median of the side);
- pipeline, whole frames: search_margin 0 (no windows around the last
  positions), to show what the windows save;
- pipeline from yuv422 (UYVY) messages;
- baseline: OpenCV's cv2.aruco.ArucoDetector alone (its default parameters
  with sub-pixel corner refinement) on the same gray frames.
Every mode runs twice, interleaved; the faster pass is reported. Accuracy:
RMS of position minus the simulator's truth (marker scale: less the mean
housing offset, its origin being its own).

Goal (issue 19): >= 240 frames/s and latency p99 < 5 ms for the pipeline
(the exit status is that of the CPU-time figures).

`capsubot track` of a video (--video-seconds, 60 by default): the run
changing direction every 2 s, filmed at 640x480, 240 fps, 0.2 mm per
pixel into an mp4 (mp4v, what OpenCV writes; rendered before any timing),
then `capsubot track VIDEO --out BAG` timed by the wall clock with every
CPU the benchmark may use (decoding and tracking in two threads), its CPU
time from the child's resource usage; the same-run baseline is decoding
the file alone (OpenCV, one thread). Goal (issue 19): under 60 s for the
60 s video on 2 cores.

Run: source env.sh && python bench/bench_tracker.py [--seconds 5] [--video-seconds 60]
Writes bench/results/tracker.json and prints a table.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

from _common import format_table, write_results
from capsubot_sim.simulator import ScheduleRequest, Simulator
from capsubot_tracker.detection import detector_parameters, predefined_dictionary
from capsubot_tracker.image_encodings import image_to_gray
from capsubot_tracker.pipeline import MarkerTracker, TrackerConfig
from capsubot_tracker.rendering import CameraView, LightingStep, MarkerRenderer, Occlusion, SimulatedCamera
from capsubot_tracker.video import VideoSource

WIDTH, HEIGHT, FPS = 640, 240, 240.0
CORE_MARKER_AHEAD = 0.035  # m
TARGET_RATE, TARGET_P99 = 240.0, 0.005
VIDEO_WIDTH, VIDEO_HEIGHT, VIDEO_FPS = 640, 480, 240.0
TARGET_VIDEO_WALL = 60.0  # s for the 60 s video


def simulated_trajectory(seconds: float):
    """Marker positions (m) of a run forward (tau = 0.7) for the first half and back (0.3)."""
    simulator = Simulator(state_rate=20_000.0)
    on = simulator.supply.max_voltage
    simulator.submit(ScheduleRequest(start_ns=0, step=0.001, voltages=[on] * 42 + [0.0] * 18))
    turn_ns = round(seconds / 2 / 0.060) * 60_000_000
    simulator.submit(ScheduleRequest(start_ns=turn_ns, step=0.001, voltages=[on] * 18 + [0.0] * 42,
                                     sequence=1))
    states = simulator.advance(round(seconds * 1e9) + 10_000_000).states
    times = states.time_ns * 1e-9
    housing, core = states.x, states.x + states.xi + CORE_MARKER_AHEAD

    def trajectory(at):
        return np.interp(at, times, housing), np.interp(at, times, core)

    return trajectory


def film(seconds: float):
    renderer = MarkerRenderer(view=CameraView(width=WIDTH, height=HEIGHT, metres_per_pixel=0.0002,
                                              rail_origin=(100.0, HEIGHT / 2.0)))
    camera = SimulatedCamera(renderer, simulated_trajectory(seconds), fps=FPS, exposure=0.001, noise=2.5,
                             lighting=(LightingStep(3.0, 0.55),), occlusions=(Occlusion('core', 1.5, 2.0),),
                             seed=11)
    return renderer, list(camera.frames(round(seconds * FPS)))


def uyvy(gray: np.ndarray) -> bytes:
    pairs = np.empty((gray.shape[0], gray.shape[1], 2), np.uint8)
    pairs[:, :, 0] = 128
    pairs[:, :, 1] = gray
    return pairs.tobytes()


class Timing:
    """Per-frame wall-clock and CPU (this thread's) time, s."""

    def __init__(self, frames: int):
        self.wall = np.empty(frames)
        self.cpu = np.empty(frames)

    def measure(self, index: int, work):
        wall, cpu = time.perf_counter_ns(), time.thread_time_ns()
        result = work(wall)
        self.cpu[index] = (time.thread_time_ns() - cpu) * 1e-9
        self.wall[index] = (time.perf_counter_ns() - wall) * 1e-9
        return result


def run_pipeline(frames, messages, encoding, step, config):
    tracker = MarkerTracker(config)
    timing = Timing(len(frames))
    housing = np.full(len(frames), np.nan)
    core = np.full(len(frames), np.nan)
    for index, (frame, data) in enumerate(zip(frames, messages, strict=True)):
        def work(started, data=data, frame=frame):
            return tracker.process(image_to_gray(data, encoding, WIDTH, HEIGHT, step), frame.stamp_ns,
                                   started_ns=started)
        result = timing.measure(index, work)
        if result.housing is not None:
            housing[index] = result.housing
        if result.core is not None:
            core[index] = result.core
    statistics = tracker.statistics()
    return timing, (housing, core), {'both_found': statistics.both_found,
                                     'metres_per_pixel': statistics.metres_per_pixel}


def run_baseline(frames):
    detector = cv2.aruco.ArucoDetector(predefined_dictionary('4X4_50'), detector_parameters())
    timing = Timing(len(frames))
    found = 0
    for index, frame in enumerate(frames):
        _, ids, _ = timing.measure(index, lambda _, image=frame.image: detector.detectMarkers(image))
        found += ids is not None and len(ids) == 2
    return timing, None, {'both_found': found}


def back_and_forth(seconds: float, stretch: float = 2.0):
    """Marker positions (m) of a run at T = 60 ms changing direction every `stretch` s: tau = 0.7
    forward, 0.3 and 0.317 back in turn (the housing stays within -7..35 mm over a minute)."""
    simulator = Simulator(state_rate=4_000.0)
    on = simulator.supply.max_voltage
    for k in range(int(seconds / stretch) + 1):
        steps = 42 if k % 2 == 0 else (18 if k % 4 == 1 else 19)
        simulator.submit(ScheduleRequest(start_ns=round(k * stretch * 1e9), step=0.001,
                                         voltages=[on] * steps + [0.0] * (60 - steps), sequence=k))
    states = simulator.advance(round(seconds * 1e9) + 10_000_000).states
    times = states.time_ns * 1e-9
    housing, core = states.x, states.x + states.xi + CORE_MARKER_AHEAD

    def trajectory(at):
        return np.interp(at, times, housing), np.interp(at, times, core)

    return trajectory


def film_video(path, seconds: float) -> int:
    """The run filmed into an mp4 (640x480, 240 fps, mp4v); the frame count."""
    renderer = MarkerRenderer(view=CameraView(width=VIDEO_WIDTH, height=VIDEO_HEIGHT, metres_per_pixel=0.0002,
                                              rail_origin=(110.0, VIDEO_HEIGHT / 2.0)))
    camera = SimulatedCamera(renderer, back_and_forth(seconds), fps=VIDEO_FPS, exposure=0.001, noise=2.5, seed=5)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*'mp4v'), VIDEO_FPS, (VIDEO_WIDTH, VIDEO_HEIGHT),
                             isColor=False)
    count = round(seconds * VIDEO_FPS)
    for frame in camera.frames(count):
        writer.write(frame.image)
    writer.release()
    return count


def track_video_benchmark(seconds: float) -> dict:
    """`capsubot track` of a filmed run against decoding the file alone (module docstring)."""
    with tempfile.TemporaryDirectory(prefix='bench_tracker_') as folder:
        video = os.path.join(folder, 'run.mp4')
        frames = film_video(video, seconds)
        started = time.perf_counter()
        with VideoSource(video) as source:
            decoded = sum(1 for _ in source.frames())
        decode_wall = time.perf_counter() - started
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        started = time.perf_counter()
        result = subprocess.run(['capsubot', 'track', video, '--out', os.path.join(folder, 'bag'), '--no-progress'],
                                capture_output=True, text=True)
        wall = time.perf_counter() - started
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if result.returncode != 0:
        raise RuntimeError(f'capsubot track failed: {result.stderr}')
    summary = result.stdout.splitlines()[0]
    positions = int(summary.split(' frames, ')[1].split(' with both')[0])
    return {'seconds': seconds, 'width': VIDEO_WIDTH, 'height': VIDEO_HEIGHT, 'fps': VIDEO_FPS, 'frames': frames,
            'decoded_frames': decoded, 'positions': positions, 'cpus': len(os.sched_getaffinity(0)),
            'load_average_1min': os.getloadavg()[0], 'wall_s': wall,
            'cpu_s': (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            'decode_only_wall_s': decode_wall, 'goal_wall_s': TARGET_VIDEO_WALL * seconds / 60.0,
            'met': wall < TARGET_VIDEO_WALL * seconds / 60.0}


def accuracy(frames, positions, relative: bool) -> dict[str, float]:
    housing, core = positions
    truth = {name: np.array([getattr(f, name) for f in frames]) for name in ('housing', 'core')}
    offset = np.nanmean(housing - truth['housing']) if relative else 0.0
    return {f'{name}_rms_error_m': float(np.sqrt(np.nanmean((measured - truth[name] - offset) ** 2)))
            for name, measured in (('housing', housing), ('core', core))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='length of the film (s)')
    parser.add_argument('--video-seconds', type=float, default=60.0, help='length of the video for capsubot track (s)')
    arguments = parser.parse_args()
    track = track_video_benchmark(arguments.video_seconds)  # before pinning: it has every CPU
    print(f"capsubot track of a {track['seconds']:g} s {track['width']}x{track['height']} {track['fps']:g} fps mp4: "
          f"{track['wall_s']:.1f} s wall ({track['cpu_s']:.1f} s CPU) on {track['cpus']} CPUs, "
          f"{track['positions']} of {track['frames']} frames with both markers; decoding alone "
          f"{track['decode_only_wall_s']:.1f} s. Goal < {track['goal_wall_s']:g} s: "
          f"{'met' if track['met'] else 'NOT met'}")
    cpu = sorted(os.sched_getaffinity(0))[-1]
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    renderer, frames = film(arguments.seconds)
    calibration = renderer.rail_calibration(0.0, 0.1)
    mono = [f.image.tobytes() for f in frames]
    yuv = [uyvy(f.image) for f in frames]
    modes = {
        'pipeline': lambda: run_pipeline(frames, mono, 'mono8', WIDTH, TrackerConfig(rail_calibration=calibration)),
        'pipeline, marker scale': lambda: run_pipeline(frames, mono, 'mono8', WIDTH, TrackerConfig()),
        'pipeline, whole frames': lambda: run_pipeline(frames, mono, 'mono8', WIDTH, TrackerConfig(
            rail_calibration=calibration, search_margin=0.0)),
        'pipeline from yuv422': lambda: run_pipeline(frames, yuv, 'yuv422', 2 * WIDTH, TrackerConfig(
            rail_calibration=calibration)),
        'baseline: OpenCV detector': lambda: run_baseline(frames),
    }
    best: dict[str, tuple] = {}
    for _ in range(2):
        for name, run in modes.items():
            outcome = run()
            if name not in best or outcome[0].cpu.sum() < best[name][0].cpu.sum():
                best[name] = outcome
    records, rows = {}, []
    for name, (timing, positions, extra) in best.items():
        record = {'frames': len(frames), **extra}
        for clock in ('wall', 'cpu'):
            times = getattr(timing, clock)
            record[clock] = {'frames_per_s': len(frames) / times.sum(), 'p50_s': float(np.percentile(times, 50)),
                             'p99_s': float(np.percentile(times, 99)), 'max_s': float(times.max())}
        if positions is not None:
            record.update(accuracy(frames, positions, relative=name == 'pipeline, marker scale'))
        records[name] = record
        rows.append([name, record['cpu']['frames_per_s'], record['cpu']['p50_s'] * 1e3, record['cpu']['p99_s'] * 1e3,
                     record['wall']['p50_s'] * 1e3, record['wall']['p99_s'] * 1e3, record['both_found'],
                     record.get('housing_rms_error_m', float('nan')) * 1e3,
                     record.get('core_rms_error_m', float('nan')) * 1e3])
    print(format_table(['mode', 'frames/s', 'CPU p50 ms', 'CPU p99 ms', 'wall p50 ms', 'wall p99 ms',
                        'both found', 'housing RMS mm', 'core RMS mm'], rows))
    main_mode, baseline = records['pipeline'], records['baseline: OpenCV detector']
    met = {clock: main_mode[clock]['frames_per_s'] >= TARGET_RATE and main_mode[clock]['p99_s'] < TARGET_P99
           for clock in ('cpu', 'wall')}
    load = os.getloadavg()[0]
    print(f"\n{len(frames)} frames {WIDTH}x{HEIGHT}, one thread on CPU {cpu}, load average {load:.2f}. "
          f"frames/s from the CPU time per frame. Goal >= {TARGET_RATE:.0f} frames/s, p99 < "
          f"{TARGET_P99 * 1e3:.0f} ms: CPU time {'met' if met['cpu'] else 'NOT met'}, wall clock "
          f"{'met' if met['wall'] else 'NOT met'} (wall includes other processes' turns on the CPU); "
          f"pipeline {main_mode['cpu']['p50_s'] / baseline['cpu']['p50_s']:.2f}x the OpenCV detector's "
          "median CPU time")
    path = write_results('tracker', {
        'frames': {'width': WIDTH, 'height': HEIGHT, 'fps': FPS, 'count': len(frames), 'metres_per_pixel': 0.0002,
                   'exposure_s': 0.001, 'noise_grey_levels': 2.5, 'core_occluded_s': [1.5, 2.0],
                   'lighting_step': {'time_s': 3.0, 'gain': 0.55}},
        'cpu': cpu, 'opencv': cv2.__version__, 'track_video': track,
        'goal': {'frames_per_s': TARGET_RATE, 'latency_p99_s': TARGET_P99, 'met_cpu_time': met['cpu'],
                 'met_wall_clock': met['wall']},
        'modes': records})
    print(f'wrote {path}')
    return 0 if met['cpu'] and track['met'] else 1


if __name__ == '__main__':
    sys.exit(main())
