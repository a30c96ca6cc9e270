"""Issue 11 acceptance, end to end: `capsubot up --record` in real time with an outside /cmd_vel
publisher, and in simulated time; every check is made on the bag alone, read with rosbags."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from capsubot_bag import rosbag2
from capsubot_bag.recording import RECORDING_REPORT_KEY
from capsubot_bringup.plan import UpOptions, suite_topics
from support.bags.reading import read_bag, stamp_seconds
from support.processes import ROOT, NodeProcess, wait_for

pytestmark = pytest.mark.e2e

COUNT = 200
RATE_HZ = 20.0
PERIODS = {'/capsubot/state': 1e-3, '/capsubot/tracking': 1 / 240}


def _up(tmp_path, *options) -> NodeProcess:
    return NodeProcess(['capsubot', 'up', *options, '--record', str(tmp_path / 'bag')], tmp_path / 'up.log')


def _ready(up: NodeProcess) -> None:
    wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 240, what='capsubot up ready')
    assert up.returncode is None, up.output()


def _stamp_gaps(messages, topic, start_s, end_s):
    """(stamp before, gap s) of every interval over 1.5 periods between start and end (s)."""
    stamps = np.sort(np.array([stamp_seconds(m.header.stamp) for _, m in messages[topic]]))
    inside = stamps[(stamps >= start_s) & (stamps <= end_s)]
    steps = np.diff(inside)
    return [(float(inside[i]), float(steps[i])) for i in np.nonzero(steps > 1.5 * PERIODS[topic])[0]]


def _send(first: int, *wait_for: str) -> dict:
    sender = subprocess.run(
        [sys.executable, str(ROOT / 'tests' / 'support' / 'ros' / 'cmd_vel_sequence.py'), '--count', str(COUNT),
         '--rate', str(RATE_HZ), '--first', str(first), '--wait-for', *wait_for],
        capture_output=True, text=True, timeout=120)
    assert sender.returncode == 0, sender.stdout + sender.stderr
    sent = json.loads(sender.stdout.strip().splitlines()[-1])
    assert sent['acked'] and sent['subscribers'] >= 2, sent  # the controller and the recorder
    return sent


def test_a_real_time_recording_holds_every_command_and_every_sample(tmp_path, ros_client):
    """Two outside publishers of 200 distinct commands at 20 Hz, each exiting right after its
    last is acknowledged: the first waits for the controller only, as a teleop would, the
    second for the controller and the recorder."""
    up = _up(tmp_path)
    with up:
        _ready(up)
        for topic in suite_topics(UpOptions(record='bag')):  # 'ready' only once all are subscribed
            assert any(info.node_name == 'recorder'
                       for info in ros_client.node.get_subscriptions_info_by_topic(topic.name)), topic
        _send(0, 'controller_node')
        _send(1000, 'controller_node', 'recorder')
        assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]

    messages = read_bag(tmp_path / 'bag')
    indices = [int(twist.angular.z) for _, twist in messages['/cmd_vel']]
    first_run = [i for i in indices if i < 1000]
    report = json.loads(rosbag2.read_metadata(tmp_path / 'bag')['custom_data'][RECORDING_REPORT_KEY])
    [cmd_vel] = [t for t in report['topics'] if t['topic'] == '/cmd_vel']
    # A volatile publisher's messages reach only the subscriptions it has matched; a new
    # participant discovers each running one after 10 ms to 2.5 s (measured), so what the
    # first publisher sent before it discovered the recorder cannot be in the bag: it is
    # reported, and all the rest is there, each once, in order.
    skipped = cmd_vel['sent_before_matching']
    assert first_run == list(range(skipped, COUNT)), (skipped, first_run[:5])
    assert [i for i in indices if i >= 1000] == list(range(1000, 1000 + COUNT)), \
        'all 200 commands of the publisher that waited for the recorder, each once, in order'
    assert cmd_vel['dropped'] == 0 and cmd_vel['written'] == len(indices)
    commands = messages['/cmd_vel']
    start, end = commands[0][0] * 1e-9, commands[-1][0] * 1e-9
    for topic in PERIODS:
        assert _stamp_gaps(messages, topic, start, end) == [], f'{topic} lost samples while driving'
    assert report['log_time'] == 'wall'
    counts = {t['topic']: t for t in report['topics']}
    for topic in ('/cmd_vel', *PERIODS):
        assert counts[topic]['dropped'] == 0, counts[topic]
    for topic in counts.values():  # anything else that went missing is reported, with its reason
        assert topic['dropped'] == sum(topic['dropped_by_reason'].values())


def test_a_simulated_time_recording_has_nothing_before_the_first_clock(tmp_path):
    up = _up(tmp_path, '--sim-time', '--real-time-factor', 'max')  # lockstep
    with up:
        _ready(up)
        drive = NodeProcess(['capsubot', 'drive', '--sim-time', '--profile', '+0.01:3',
                             '--wait-for', 'controller_node', '--wait-for', 'recorder'],
                            tmp_path / 'drive.log')
        with drive:
            assert drive.wait(timeout=120) == 0, drive.output()
        assert up.stop(signal.SIGINT, timeout=60) == 0, up.output()[-3000:]

    messages = read_bag(tmp_path / 'bag')
    clocks = messages['/clock']
    first_clock_ns = clocks[0][1].clock.sec * 10 ** 9 + clocks[0][1].clock.nanosec
    assert clocks[0][0] == first_clock_ns, 'the first /clock is logged at its own time'
    earliest = min(t for topic in messages.values() for t, _ in topic)
    assert earliest == first_clock_ns, 'no message logged before the first /clock'
    held = [t for topic, items in messages.items() if topic != '/clock'
            for t, _ in items if t == first_clock_ns]
    assert held, 'what came before the first /clock (start-up logs) is kept, stamped with it'
    information = rosbag2.read_metadata(tmp_path / 'bag')
    assert information['starting_time']['nanoseconds_since_epoch'] == first_clock_ns
    last = max(t for topic in messages.values() for t, _ in topic)
    assert information['duration']['nanoseconds'] == last - first_clock_ns
    report = json.loads(information['custom_data'][RECORDING_REPORT_KEY])
    assert report['log_time'] == 'simulated' and report['first_clock_ns'] == first_clock_ns
    assert 0 < report['stamped_at_first_clock'] <= len(held)  # and those received right after it
