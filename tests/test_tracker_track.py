"""`capsubot track` on rendered videos of a simulated run (issue 19's acceptance, the video path).

A simulated run is recorded as `capsubot up --record` would record it (capsubot/schedule and
the simulator's exact capsubot/tracking at 240 Hz): forward at T = 60 ms, tau = 0.7, then
back at tau = 0.3. The simulated camera films it at 0.2 mm per pixel, at several resolutions
and 60-240 fps, with motion blur, sensor noise, a lighting step and the core covered for
0.5 s, into the kinds of files a lab has (mp4, avi). `capsubot track VIDEO --run RUN
--start-time T` makes a bag of them, read here with rosbags (an independent reader):
positions within 0.1 mm RMS of the simulator's, every covered frame without a message, every
other frame with one; `capsubot analyze` of it gives each stretch's velocity within 1 % of
the analysis of the simulator's own tracking.
"""
from __future__ import annotations

import json
import subprocess
import types

import cv2
import numpy as np
import pytest
import yaml

from capsubot_bag import rosbag2
from capsubot_sim.sample_encoding import TRACKING_FIELDS, HeaderedEncoder
from capsubot_sim.simulator import ScheduleRequest, Simulator
from capsubot_tracker.rendering import CameraView, LightingStep, MarkerRenderer, Occlusion, SimulatedCamera
from support.bags.reading import read_bag, stamp_seconds

MM = 1e-3
SCALE = 0.0002              # m/px
CORE_MARKER_AHEAD = 0.035   # m: the core marker's centre ahead of x + xi
STRETCHES = ((1.0, 0.7), (5.0, 0.3))   # (start s, duty) at T = 60 ms, 4 s each
END = 9.0                   # s: the output off
COVERED = Occlusion('core', 2.0, 2.5)  # 0.5 s
VIDEO_START = 0.25          # s of the run's clock at the video's first frame
SETTLE = 0.5                # s


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """The recorded run (a bag) and the exact marker positions as functions of time."""
    folder = tmp_path_factory.mktemp('run')
    simulator = Simulator(state_rate=20_000.0)
    on = simulator.supply.max_voltage
    schedules = []
    for sequence, (start, duty) in enumerate(STRETCHES):
        on_steps = round(60 * duty)
        request = ScheduleRequest(start_ns=round(start * 1e9), step=0.001,
                                  voltages=[on] * on_steps + [0.0] * (60 - on_steps), sequence=sequence)
        assert simulator.submit(request).accepted
        schedules.append((request, 0.060, on_steps / 60))
    off = ScheduleRequest(start_ns=round(END * 1e9), step=0.001, voltages=[0.0], output_enabled=False,
                          sequence=len(STRETCHES))
    assert simulator.submit(off).accepted
    schedules.append((off, 0.0, 0.0))
    result = simulator.advance(round((END + 0.5) * 1e9))
    states, samples = result.states, result.tracking
    bag = folder / 'run'
    with rosbag2.BagWriter(bag) as writer:
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule'))
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'))
        entries = [(request.start_ns - 100_000_000, '/capsubot/schedule', schedule_message(request, period, duty))
                   for request, period, duty in schedules]
        encoded = HeaderedEncoder('rail', TRACKING_FIELDS).encode(samples)
        entries += [(int(t), '/capsubot/tracking', data) for t, data in zip(samples.time_ns, encoded, strict=True)]
        for log_time, topic, data in sorted(entries, key=lambda entry: entry[0]):
            writer.write(topic, data, log_time)
    times = states.time_ns * 1e-9
    housing, core = states.x.copy(), states.x + states.xi + CORE_MARKER_AHEAD

    def trajectory(at):
        return np.interp(at, times, housing), np.interp(at, times, core)
    return types.SimpleNamespace(bag=bag, trajectory=trajectory, folder=folder)


def schedule_message(request: ScheduleRequest, period: float, duty: float) -> bytes:
    from rclpy.serialization import serialize_message

    from capsubot_msgs.msg import VoltageSchedule
    message = VoltageSchedule(sequence=request.sequence, step=request.step,
                              voltages=[float(v) for v in request.voltages],
                              output_enabled=request.output_enabled, requested_period=period,
                              requested_duty=duty, amplitude=max(request.voltages), period=period, duty=duty,
                              on_steps=round(duty * 60), reason='command' if request.output_enabled else 'stop')
    message.start_time.sec, message.start_time.nanosec = divmod(request.start_ns, 10**9)
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(request.start_ns - 100_000_000, 10**9)
    return serialize_message(message)


def film(run, path, *, width, height, fps, exposure, fourcc):
    """The run filmed from VIDEO_START to END; the rail calibration file of that camera."""
    renderer = MarkerRenderer(view=CameraView(width=width, height=height, metres_per_pixel=SCALE,
                                              rail_origin=(100.0, height / 2.0)))
    camera = SimulatedCamera(renderer, run.trajectory, fps=fps, exposure=exposure, noise=2.5,
                             lighting=(LightingStep(4.0, 0.55),), occlusions=(COVERED,), seed=5,
                             start_time=VIDEO_START)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), fps, (width, height), isColor=False)
    assert writer.isOpened()
    frames = []
    for frame in camera.frames(round((END - VIDEO_START) * fps)):
        writer.write(frame.image)
        frames.append(frame)
    writer.release()
    calibration = renderer.rail_calibration(0.0, 0.1)
    rail = path.with_suffix('.rail.yaml')
    rail.write_text(yaml.safe_dump({'image_width': width, 'image_height': height,
                                    'point_a': list(calibration.point_a), 'point_b': list(calibration.point_b),
                                    'distance': calibration.distance}))
    return frames, rail


def analyze(bag, out) -> list[dict]:
    result = subprocess.run(['capsubot', 'analyze', str(bag), '--out', str(out), '--json', '--no-plots',
                             '--no-model', '--settle', str(SETTLE)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return [row for row in json.loads(result.stdout)['stretches'] if row['driving']]


@pytest.mark.parametrize('width, height, fps, exposure, fourcc, suffix, by_rate', [
    (800, 160, 240.0, 0.001, 'mp4v', '.mp4', False),
    (960, 200, 120.0, 0.002, 'MJPG', '.avi', True),
    (1280, 240, 60.0, 0.002, 'mp4v', '.mp4', True),
])
def test_a_video_of_the_run_tracks_to_the_simulators_positions_and_velocities(
        run, tmp_path, width, height, fps, exposure, fourcc, suffix, by_rate):
    video = tmp_path / f'run{suffix}'
    frames, rail = film(run, video, width=width, height=height, fps=fps, exposure=exposure, fourcc=fourcc)
    tracked = tmp_path / 'tracked'
    command = ['capsubot', 'track', str(video), '--out', str(tracked), '--rail-calibration', str(rail),
               '--run', str(run.bag), '--start-time', str(VIDEO_START), '--no-progress',
               '--preview', str(tmp_path / 'strip.png')]
    result = subprocess.run(command + (['--fps', str(fps)] if by_rate else []), capture_output=True, text=True,
                            timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    print(result.stdout)

    messages = read_bag(tracked)
    stamps = np.array([round(stamp_seconds(m.header.stamp) * 1e9) for _, m in messages['/capsubot/tracking']])
    housing = np.array([m.housing for _, m in messages['/capsubot/tracking']])
    core = np.array([m.core for _, m in messages['/capsubot/tracking']])
    visible = [f for f in frames if f.housing_visible and f.core_visible]
    np.testing.assert_allclose(stamps, [f.stamp_ns for f in visible], atol=2_000)  # the frames, no other
    covered = [f for f in frames if COVERED.start <= f.stamp_ns * 1e-9 < COVERED.stop]
    assert len(covered) == round(0.5 * fps) and not any(f.core_visible for f in covered)
    true_housing, true_core = run.trajectory(stamps * 1e-9)
    errors = {'housing': housing - true_housing, 'core': core - true_core}
    for name, error in errors.items():
        rms = float(np.sqrt(np.mean(error ** 2)))
        print(f'{width}x{height} {fps:g} fps {suffix}: {name} RMS {rms / MM:.4f} mm, worst '
              f'{np.abs(error).max() / MM:.4f} mm')
        assert rms < 0.1 * MM, name
    assert len(messages['/capsubot/schedule']) == len(STRETCHES) + 1, 'the run is merged'

    camera_rows = analyze(tracked, tmp_path / 'camera_analysis')
    simulator_rows = analyze(run.bag, tmp_path / 'simulator_analysis')
    assert len(camera_rows) == len(simulator_rows) == len(STRETCHES)
    for camera_row, simulator_row in zip(camera_rows, simulator_rows, strict=True):
        measured, truth = camera_row['velocity_m_s'], simulator_row['velocity_m_s']
        print(f"stretch {camera_row['stretch']} (duty {camera_row['duty']}): camera {measured * 1e3:+.4f} mm/s, "
              f"simulator {truth * 1e3:+.4f} mm/s ({100 * (measured / truth - 1):+.3f} %)")
        assert measured == pytest.approx(truth, rel=0.01)
    assert (tmp_path / 'strip.png').stat().st_size > 10_000
