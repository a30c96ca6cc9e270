"""End to end through the camera path (issue 19's acceptance): `capsubot up --sim-time
--camera-sim`: sim_node -> capsubot/state -> camera_sim_node -> image_raw -> tracker_node ->
capsubot/tracking -> controller_node, every node in its own process over DDS, in simulated
time at a modest factor; checks made on the recorded bag (rosbags, an independent reader) and
on simulated-time outcomes only.

1. The camera measures what the simulator did: at 0.2 mm per pixel, with motion blur, noise,
   a lighting step and the core covered for 0.5 s, positions within 0.1 mm RMS of the
   simulator's own (capsubot/sim_tracking, the truth beside the measurement, with the same
   marker offsets), no position while the core is covered, and `capsubot analyze` of the
   camera's tracking within 1 % of its analysis of the simulator's, stretch by stretch.
2. Closed loop through the camera with a model 20 % off (the simulator's friction 1.2 times
   the map's): each commanded stretch within 3 %, measured on the simulator's truth.
"""
from __future__ import annotations

import json
import re
import signal
import subprocess

import numpy as np
import pytest
import yaml

from support.bags.reading import commanded_stretches, housing_velocity, read_bag, stamp_seconds
from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e

# Simulated seconds per wall second, and the camera's frame rate: the simulated camera and the
# tracker cost about 5 ms of CPU per frame between them, beside the simulator, the recorder and
# the rest. The camera path is paced by the wall clock (it takes no part in lockstep), so the
# factor is the margin against a busy machine: at a quarter of real time the driver's watchdog
# (1 s of wall time, at least 0.5 simulated s) gives the controller 2 s of wall time; at half
# speed a full run once starved it for 1 s, beside the identification's two processes on the
# other worker, and the driver latched off. (The video tests film at 60-240 fps.)
RTF = 0.25
FPS = 60.0
MM = 1e-3
CORE_MARKER_AHEAD = 0.035  # m: the core marker's centre ahead of x + xi, in the simulator's truth too


def write_parameters(path, sections: dict) -> str:
    path.write_text(yaml.safe_dump({name: {'ros__parameters': values} for name, values in sections.items()}))
    return str(path)


def rail_calibration(path, *, width, height, origin_x, scale, distance) -> str:
    """The rail calibration a lab would read off the simulated camera: rail 0 and `distance` (m)."""
    middle = height / 2.0
    path.write_text(yaml.safe_dump({'image_width': width, 'image_height': height, 'point_a': [origin_x, middle],
                                    'point_b': [origin_x + distance / scale, middle], 'distance': distance}))
    return str(path)


def run_suite(tmp_path, client, params: str, profile: str, *extra: str):
    """capsubot up with the camera path and recording, `capsubot drive --profile`, then, once the
    tracker has processed every frame up to the drive's end (a camera slower than the simulator
    falls behind, never loses frames), Ctrl-C; the bag and capsubot up's output."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    client.collect(Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    client.collect(DiagnosticArray, '/diagnostics', 50)

    def tracker_processed_until() -> float:
        for array_message in reversed(client.messages('/diagnostics')):
            for status in array_message.status:
                if status.name == 'capsubot_tracker: tracker':
                    return float({kv.key: kv.value for kv in status.values}['processed_until_s'] or 0.0)
        return 0.0

    bag = tmp_path / 'bag'
    up = NodeProcess(['capsubot', 'up', '--sim-time', '--real-time-factor', str(RTF), '--camera-sim',
                      '--record', str(bag), '--params', params, *extra], tmp_path / 'up.log')
    with up:
        wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 180, what='capsubot up ready')
        assert up.returncode is None, up.output()[-3000:]
        drive = NodeProcess(['capsubot', 'drive', '--sim-time', '--profile', profile, '--wait-for', 'controller_node',
                             '--wait-for', 'recorder'], tmp_path / 'drive.log')
        with drive:
            assert drive.wait(timeout=600) == 0, drive.output()
        clock = client.messages('/clock')[-1].clock
        end = clock.sec + clock.nanosec * 1e-9
        wait_for(lambda: tracker_processed_until() >= end, 300, what=f'the tracker to reach {end:.3f} s')
        assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]
    return bag, up.output()


def analyze(bag, out, *extra: str) -> list[dict]:
    result = subprocess.run(['capsubot', 'analyze', str(bag), '--out', str(out), '--json', '--no-plots',
                             '--no-model', '--settle', '1.0', *extra], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)['stretches']


def positions(messages, topic):
    items = messages.get(topic, [])
    stamps = np.array([round(stamp_seconds(m.header.stamp) * 1e9) for _, m in items], dtype=np.int64)
    return stamps, np.array([m.housing for _, m in items]), np.array([m.core for _, m in items])


def test_the_camera_measures_what_the_simulator_did(tmp_path, ros_client):
    # 104 mm of rail in view: the housing from -2 to 24 mm, its marker's margin 13 mm further
    # back; the core marker 35 mm ahead, +-9 mm, its margin 13 mm further on.
    width, height, fps, exposure, scale, origin_x = 520, 150, FPS, 0.002, 0.0002, 90.0
    covered = (3.0, 3.5)  # s of simulated time: the core covered
    rail = rail_calibration(tmp_path / 'rail.yaml', width=width, height=height, origin_x=origin_x, scale=scale,
                            distance=0.08)
    params = write_parameters(tmp_path / 'params.yaml', {
        'sim_node': {'core_marker_offset': CORE_MARKER_AHEAD},
        'camera_sim_node': {'width': width, 'height': height, 'fps': fps, 'exposure': exposure,
                            'metres_per_pixel': scale, 'rail_origin_x': origin_x, 'rail_origin_y': height / 2.0,
                            'core_marker_offset': CORE_MARKER_AHEAD, 'noise': 2.5, 'lighting_time': 5.0,
                            'lighting_gain': 0.55, 'occluded_marker': 'core', 'occlusion_start': covered[0],
                            'occlusion_duration': covered[1] - covered[0], 'encoding': 'yuv422'},
        'tracker_node': {'rail_calibration': rail}})
    bag, output = run_suite(tmp_path, ros_client, params, '+0.006:4,0:1,-0.006:4')
    messages = read_bag(bag)
    assert '/image_raw' not in messages, 'the frames are not recorded'
    stamps, housing, core = positions(messages, '/capsubot/tracking')
    truth_stamps, truth_housing, truth_core = positions(messages, '/capsubot/sim_tracking')
    print(f'{width}x{height} at {fps:g} fps: {len(stamps)} positions of the frames of '
          f'{messages["/clock"][-1][1].clock.sec} s')
    inside = (stamps >= truth_stamps[0]) & (stamps <= truth_stamps[-1])
    true_housing = np.interp(stamps[inside], truth_stamps, truth_housing)
    true_core = np.interp(stamps[inside], truth_stamps, truth_core)
    for name, error in (('housing', housing[inside] - true_housing), ('core', core[inside] - true_core)):
        rms = float(np.sqrt(np.mean(error ** 2)))
        print(f'  {name}: RMS {rms / MM:.4f} mm, worst {np.abs(error).max() / MM:.4f} mm')
        assert rms < 0.1 * MM, name
    seconds = stamps * 1e-9
    assert not np.any((seconds >= covered[0]) & (seconds < covered[1])), 'a position while the core was covered'
    before = np.any((seconds >= covered[0] - 0.5) & (seconds < covered[0]))
    after = np.any((seconds >= covered[1]) & (seconds < covered[1] + 0.5))
    assert before and after, 'positions on either side of the occlusion'

    camera_rows = analyze(bag, tmp_path / 'camera')
    simulator_rows = analyze(bag, tmp_path / 'simulator', '--tracking-topic', 'capsubot/sim_tracking')
    compared = 0
    for camera_row, simulator_row in zip(camera_rows, simulator_rows, strict=True):
        if not camera_row['driving'] or camera_row['end_s'] - camera_row['start_s'] < 2.0:
            continue
        measured, truth = camera_row['velocity_m_s'], simulator_row['velocity_m_s']
        print(f"  stretch {camera_row['stretch']}: camera {measured * 1e3:+.4f} mm/s, simulator "
              f"{truth * 1e3:+.4f} mm/s ({100 * (measured / truth - 1):+.3f} %)")
        assert measured == pytest.approx(truth, rel=0.01)
        compared += 1
    assert compared == 2, (camera_rows, output[-3000:])


def test_closed_loop_through_the_camera_corrects_a_model_20_percent_off(tmp_path, ros_client):
    from capsubot_sim.model import ModelParams
    speed, stretch, settle = 0.006, 16.0, 6.0
    width, height, scale, origin_x = 400, 80, 0.0005, 40.0
    params = write_parameters(tmp_path / 'params.yaml', {
        'sim_node': {'model.mu': 1.2 * ModelParams().mu},  # the controller's map: Table 1
        'camera_sim_node': {'width': width, 'height': height, 'fps': FPS, 'exposure': 0.002,
                            'metres_per_pixel': scale, 'rail_origin_x': origin_x, 'rail_origin_y': height / 2.0,
                            'noise': 2.0},
        'tracker_node': {'shortest_period': 0.067}})  # 60 fps: 4 positions in the shortest period
    bag, output = run_suite(tmp_path, ros_client, params, f'+{speed}:{stretch},-{speed}:{stretch}', '--closed-loop')
    messages = read_bag(bag)
    statuses = [m for _, m in messages['/capsubot/controller_status']]
    assert {m.mode for m in statuses if m.commanded_velocity} == {'closed_loop'}
    measured = [m.measured_velocity for m in statuses if m.commanded_velocity and np.isfinite(m.measured_velocity)]
    assert len(measured) > 10, 'the controller measured the velocity from the camera'
    moving = [s for s in commanded_stretches(messages) if s[2] != 0.0 and s[1] - s[0] > stretch / 2]
    assert [s[2] for s in moving] == [speed, -speed], output[-3000:]
    for start, end, commanded in moving:
        achieved = housing_velocity(messages, start + settle, end, topic='/capsubot/sim_tracking')
        print(f'closed loop through the camera, simulator mu x 1.2: commanded {commanded * 1e3:+.3f} mm/s, '
              f'achieved {achieved * 1e3:+.3f} mm/s ({100 * (achieved / commanded - 1):+.2f} %)')
        assert achieved == pytest.approx(commanded, rel=0.03)


def test_capsubot_up_starts_the_tracker_beside_a_supply(tmp_path):
    """--backend scpi --tracker camera.yaml: the tracker (here playing a video file, as with no
    camera driver) beside the driver and the controller, its positions recorded."""
    import cv2

    from capsubot_tracker.rendering import CameraView, MarkerRenderer, SimulatedCamera
    from support.instruments.supply_emulator import SupplyEmulator
    renderer = MarkerRenderer(view=CameraView(width=400, height=160, rail_origin=(100.0, 80.0)))
    film = SimulatedCamera(renderer, lambda t: (0.010 * t, 0.010 * t + CORE_MARKER_AHEAD), fps=60.0, exposure=0.0)
    video = tmp_path / 'rail.avi'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*'FFV1'), 60.0, (400, 160), isColor=False)
    for frame in film.frames(60):
        writer.write(frame.image)
    writer.release()
    rail = rail_calibration(tmp_path / 'rail.yaml', width=400, height=160, origin_x=100.0, scale=0.0002,
                            distance=0.05)
    camera = write_parameters(tmp_path / 'camera.yaml', {'tracker_node': {
        'source': str(video), 'rail_calibration': rail, 'shortest_period': 0.067}})
    bag = tmp_path / 'bag'
    with SupplyEmulator(tmp_path) as emulator:
        up = NodeProcess(['capsubot', 'up', '--backend', 'scpi', '--resource', emulator.resource, '--tracker', camera,
                          '--record', str(bag)], tmp_path / 'up.log')
        with up:
            wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 180, what='capsubot up ready')
            assert up.returncode is None, up.output()[-3000:]
            assert 'tracker_node is up' in up.output()
            wait_for(lambda: f'{video} ended after 60 frames' in up.output(), 60, what='the video played')
            assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]
    messages = read_bag(bag)
    stamps, housing, _ = positions(messages, '/capsubot/tracking')
    # A reader that matched the tracker's writer after its first messages misses those, and
    # the recorder says how many (DDS matches each reader on its own).
    report = re.search(r'/capsubot/tracking: received (\d+), written \d+, dropped 0(?:; its publishers had sent '
                       r'(\d+) before)?', up.output())
    assert report and int(report.group(1)) == len(stamps) > 0, up.output()[-3000:]
    assert len(stamps) + int(report.group(2) or 0) == 60, 'every frame of the video gave a position'
    first = 60 - len(stamps)
    np.testing.assert_allclose(np.diff(stamps), 1e9 / 60.0, atol=1_000)  # the file's frame times
    np.testing.assert_allclose(housing - housing[0], 0.010 * np.arange(len(stamps)) / 60.0, atol=3e-5)
    assert housing[0] == pytest.approx(0.010 * first / 60.0, abs=3e-5)
    assert 'tracker_node 0' in up.output(), 'stopped cleanly with the suite'
