"""Benchmark: what a recorder that does not run for a while loses of a latched topic, by the
writer's history depth (why capsubot/schedule and capsubot/supply_state keep 100).

A publisher process publishes a latched (reliable, transient-local) topic at --rate Hz; the
installed recorder (`capsubot record`, its own process) records it; while the publisher
runs the recorder is stopped (SIGSTOP) for --stop seconds, as a process starved of CPU
is, then continued. Per writer depth: the samples published, the recorder's losses
(missed_in_dds in its report) and what the bag holds. Baseline in the same run: depth 1,
the latched profile the schedule had. Goal: no loss with the suite's depth (100).

JSON: bench/results/latched_history.json.

    python bench/bench_latched_history.py [--depths 1,100] [--rate 2] [--stop 4]
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

from _common import format_table, write_results

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOPIC = '/bench/latched'
GOAL_DEPTH = 100


def publish(depth: int, rate: float, seconds: float) -> None:
    """Publisher process: once the recorder subscribes, `rate` samples per second for `seconds`."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node('bench_latched_publisher')
    publisher = node.create_publisher(String, TOPIC, QoSProfile(
        depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    deadline = time.monotonic() + 60.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    print('publishing', flush=True)
    sent = 0
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        sent += 1
        publisher.publish(String(data=str(sent)))
        time.sleep(1.0 / rate)
    time.sleep(3.0)  # past a heartbeat: what can be repaired is
    print(json.dumps({'published': sent}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def run_case(depth: int, rate: float, stop: float, directory: pathlib.Path) -> dict:
    bag = directory / f'depth_{depth}'
    capsubot = str(ROOT / 'install' / 'capsubot_bringup' / 'lib' / 'capsubot_bringup' / 'capsubot')
    recorder = subprocess.Popen([capsubot, 'record', '-o', str(bag), '--topics', TOPIC],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seconds = stop + 4.0
    publisher = subprocess.Popen([sys.executable, __file__, '--publish', str(depth), '--rate', str(rate),
                                  '--seconds', str(seconds)], stdout=subprocess.PIPE, text=True)
    assert publisher.stdout is not None
    publisher.stdout.readline()  # 'publishing'
    time.sleep(1.0)
    os.kill(recorder.pid, signal.SIGSTOP)
    time.sleep(stop)
    os.kill(recorder.pid, signal.SIGCONT)
    result = json.loads(publisher.stdout.readline())
    publisher.wait(timeout=60)
    recorder.send_signal(signal.SIGINT)
    recorder.wait(timeout=60)
    from capsubot_bag import recording, rosbag2
    report = json.loads(rosbag2.read_metadata(bag)['custom_data'][recording.RECORDING_REPORT_KEY])
    [topic] = [t for t in report['topics'] if t['topic'] == TOPIC]
    return {'depth': depth, 'published': result['published'], 'in_bag': topic['written'],
            'missed_in_dds': topic['dropped_by_reason']['missed_in_dds'],
            'published_while_stopped': int(stop * rate)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--depths', default=f'1,{GOAL_DEPTH}')
    parser.add_argument('--rate', type=float, default=2.0, help='latched samples per second')
    parser.add_argument('--stop', type=float, default=4.0, help='seconds the recorder is stopped')
    parser.add_argument('--publish', type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument('--seconds', type=float, default=0.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publish is not None:
        publish(args.publish, args.rate, args.seconds)
        return
    with tempfile.TemporaryDirectory() as directory:
        cases = [run_case(int(depth), args.rate, args.stop, pathlib.Path(directory))
                 for depth in args.depths.split(',')]
    print(format_table(['depth', 'published', 'published while stopped', 'in the bag', 'missed in DDS'],
                       [[c['depth'], c['published'], c['published_while_stopped'], c['in_bag'],
                         c['missed_in_dds']] for c in cases]))
    path = write_results('latched_history', {
        'rate_hz': args.rate, 'stopped_s': args.stop, 'goal_depth': GOAL_DEPTH, 'cases': cases})
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
