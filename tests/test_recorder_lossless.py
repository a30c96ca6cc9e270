"""Issue 11: the recorder loses nothing silently, closes whole on repeated signals, and writes what
rosbag2 writes. Every bag is read back with rosbags (independent of the product's reader)."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String

from capsubot_bag import rosbag2
from capsubot_bag.recording import RECORDING_REPORT_KEY
from support.processes import NodeProcess, executable, wait_for

STORE = get_typestore(Stores.ROS2_JAZZY)
CAPSUBOT = str(executable('capsubot_bringup', 'capsubot'))
BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


def _read(bag) -> dict[str, list[tuple[int, str]]]:
    """topic -> [(log time, text)] of the std_msgs/String messages of a bag, read by rosbags."""
    found: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for connection, log_time, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            found.setdefault(connection.topic, []).append((log_time, getattr(message, 'data', '')))
    return found


def _recorder(tmp_path, **parameters) -> NodeProcess:
    return NodeProcess.node('capsubot_bag', 'recorder', tmp_path, parameters={
        'output': str(tmp_path / 'bag'), 'discovery_interval': 0.05, **parameters})


def _report(bag) -> dict:
    return json.loads(rosbag2.read_metadata(bag)['custom_data'][RECORDING_REPORT_KEY])


@pytest.mark.parametrize('signals, pause_s', [((signal.SIGINT, signal.SIGINT), 0.0),
                                              ((signal.SIGINT, signal.SIGINT), 0.05),
                                              ((signal.SIGINT, signal.SIGTERM), 0.0),
                                              ((signal.SIGTERM, signal.SIGINT), 0.05)])
def test_repeated_signals_to_the_process_group_still_close_the_bag_whole(tmp_path, ros_client, signals, pause_s):
    """A terminal's Ctrl-C reaches every process of the group, then a launcher sends its own."""
    topic = '/lossless/chatter'
    publisher = ros_client.publisher(String, topic, 1000)
    stop = threading.Event()
    sent = []

    def publish():
        while not stop.is_set():
            sent.append(f'message {len(sent):06d}')
            publisher.publish(String(data=sent[-1]))
            time.sleep(0.001)

    with _recorder(tmp_path, topics=[topic], storage_chunk_size=16384) as recorder:
        ros_client.wait_for_subscribers(publisher, timeout=30.0)
        thread = threading.Thread(target=publish)
        thread.start()
        try:
            wait_for(lambda: len(sent) > 800, 30.0, what='messages published')
            group = os.getpgid(recorder.process.pid)
            for sig in signals:
                try:
                    os.killpg(group, sig)
                except ProcessLookupError:
                    break  # already closed and gone
                time.sleep(pause_s)
            assert recorder.wait(60.0) == 0, recorder.output()
        finally:
            stop.set()
            thread.join()
    log = recorder.output()
    assert 'Traceback' not in log and 'KeyboardInterrupt' not in log, log
    assert re.search(r'recorded \d+ of \d+ received messages on 1 topics', log), log
    [file] = rosbag2.bag_files(tmp_path / 'bag')
    assert rosbag2.has_summary(file) and (tmp_path / 'bag' / 'metadata.yaml').exists()
    texts = [text for _, text in _read(tmp_path / 'bag')[topic]]
    first = sent.index(texts[0])
    assert texts == sent[first:first + len(texts)], 'contiguous: nothing lost in between'
    assert len(texts) > 700
    report = _report(tmp_path / 'bag')
    assert report['totals'] == {'received': len(texts), 'written': len(texts), 'dropped': 0}


def test_a_stalled_recorder_counts_every_message_it_missed(tmp_path, ros_client):
    """The recorder is stopped (SIGSTOP) while a best-effort publisher sends more than DDS can
    hold for it: what is missing from the bag is exactly what it reports as dropped. A
    best-effort topic's transport losses are lost by design: counted on /diagnostics and in
    the bag's report, said once at the end, never a WARN status or a warning every second."""
    topic = '/lossless/burst'
    publisher = ros_client.publisher(String, topic, BEST_EFFORT)
    quiet = ros_client.publisher(String, '/lossless/quiet', 10)  # a topic without drops beside it
    ros_client.collect(DiagnosticArray, '/diagnostics', 50)
    with _recorder(tmp_path, topics=[topic, '/lossless/quiet']) as recorder:
        ros_client.wait_for_subscribers(publisher, timeout=30.0)
        ros_client.wait_for_subscribers(quiet, timeout=30.0)
        quiet.publish(String(data='fine'))
        sent = 0

        def send(count, pause_s=0.0):
            nonlocal sent
            for _ in range(count):
                publisher.publish(String(data=f'{sent:06d}'))
                sent += 1
                if pause_s:
                    time.sleep(pause_s)
        send(200, 0.002)
        time.sleep(0.5)
        recorder.send_signal(signal.SIGSTOP)
        try:
            send(6000)
            time.sleep(0.3)
        finally:
            recorder.send_signal(signal.SIGCONT)
        time.sleep(0.5)
        send(200, 0.002)
        def counted_drops() -> int:
            values = [{kv.key: kv.value for kv in s.values} for m in ros_client.messages('/diagnostics')
                      for s in m.status if s.name == 'capsubot_bag: recorder']
            return int(values[-1].get(f'{topic} dropped', 0)) if values else 0
        wait_for(lambda: counted_drops() > 1000, 20.0,
                 what='the recorder counting the stall\'s losses on /diagnostics')
        time.sleep(1.0)
        assert recorder.stop() == 0, recorder.output()
    texts = [text for _, text in _read(tmp_path / 'bag')[topic]]
    missing = sent - len(texts)
    assert missing > 1000, 'the stall must have lost messages for this test to mean anything'
    [counts] = [t for t in _report(tmp_path / 'bag')['topics'] if t['topic'] == topic]
    assert counts['written'] == len(texts) == counts['received']
    assert counts['dropped'] == counts['dropped_by_reason']['missed_in_dds'] == missing
    assert re.search(rf'{topic}: received {len(texts)}, written {len(texts)}, dropped {missing} '
                     r'\(lost in transport: best effort by design\)', recorder.output())
    assert 'messages dropped in the last' not in recorder.output(), 'expected losses are no warning'
    # The final report logs drops as warnings and the rest as information, every line of it.
    assert 'Logger severity' not in recorder.output() and 'Traceback' not in recorder.output()
    assert re.search(r'/lossless/quiet: received 1, written 1, dropped 0', recorder.output())
    assert re.search(r'recorded \d+ of \d+ received messages on 2 topics', recorder.output())
    statuses = [s for m in ros_client.messages('/diagnostics') for s in m.status
                if s.name == 'capsubot_bag: recorder']
    assert all(s.level == s.OK for s in statuses), [s.message for s in statuses if s.level != s.OK]
    values = {kv.key: kv.value for kv in statuses[-1].values}
    assert int(values[f'{topic} dropped']) == int(values[f'{topic} dropped missed_in_dds']) > 1000


def test_publish_time_is_the_source_timestamp_and_log_time_the_reception(tmp_path, ros_client):
    topic = '/lossless/timed'
    publisher = ros_client.publisher(String, topic, 100)
    windows = []
    with _recorder(tmp_path, topics=[topic]) as recorder:
        ros_client.wait_for_subscribers(publisher, timeout=30.0)
        for i in range(50):
            before = time.time_ns()
            publisher.publish(String(data=str(i)))
            windows.append((before, time.time_ns()))
            time.sleep(0.005)
        time.sleep(0.5)
        assert recorder.stop() == 0, recorder.output()
    with open(rosbag2.bag_files(tmp_path / 'bag')[0], 'rb') as stream:
        from mcap.reader import make_reader
        messages = [m for _, _, m in make_reader(stream).iter_messages(log_time_order=True)]
    assert len(messages) == 50
    for (before, after), message in zip(windows, messages, strict=False):
        assert before <= message.publish_time <= after, 'the publisher sent it between the two'
        assert message.publish_time < message.log_time < message.publish_time + 1_000_000_000


def test_declared_topics_are_recorded_from_their_first_message_and_listed_without_any(tmp_path, ros_client):
    declared = ['/lossless/early std_msgs/msg/String reliable volatile',
                '/lossless/never std_msgs/msg/String reliable volatile']
    with _recorder(tmp_path, topics=['/lossless/early', '/lossless/never'],
                   declared_topics=declared, discovery_interval=30.0) as recorder:
        wait_for(lambda: all(any(i.node_name == 'recorder' for i in
                                 ros_client.node.get_subscriptions_info_by_topic(t))
                             for t in ('/lossless/early', '/lossless/never')),
                 30.0, what='the recorder subscribed before any publisher exists')
        publisher = ros_client.publisher(String, '/lossless/early', 100)
        ros_client.wait_for_subscribers(publisher, timeout=30.0)
        for i in range(50):
            publisher.publish(String(data=str(i)))
        from rclpy.duration import Duration
        assert publisher.wait_for_all_acked(Duration(seconds=10.0))
        wrong = ros_client.publisher(String, '/lossless/never',
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        wait_for(lambda: 'NOT recorded' in recorder.output(), 30.0, what='the incompatible publisher reported')
        wrong.publish(String(data='lost to QoS'))
        assert recorder.stop() == 0, recorder.output()
    assert re.search(r'/lossless/never: publisher /test_client offers best_effort.*NOT recorded',
                     recorder.output())
    information = rosbag2.read_metadata(tmp_path / 'bag')
    assert {t['topic_metadata']['name']: t['message_count'] for t in information['topics_with_message_count']} == {
        '/lossless/early': 50, '/lossless/never': 0}
    reader = Rosbag2Reader(tmp_path / 'bag')
    reader.open()
    try:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/lossless/early': 50, '/lossless/never': 0}
        assert [STORE.deserialize_cdr(raw, c.msgtype).data for c, _, raw in reader.messages()] == [
            str(i) for i in range(50)]
    finally:
        reader.close()


def _bag_with_tracking(path, count=600):
    """A small recording that analyze can cut into stretches: a schedule and 0.01 s tracking."""
    from rclpy.serialization import serialize_message

    from capsubot_msgs.msg import Tracking, VoltageSchedule
    writer = rosbag2.BagWriter(path, chunk_size=2048).open()
    writer.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'))
    writer.add_topic(rosbag2.TopicMetadata('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule'))
    schedule = VoltageSchedule(sequence=1, step=0.001, output_enabled=True, amplitude=12.0, period=0.1,
                               duty=0.3, on_steps=30, reason='command')
    schedule.start_time.sec = 10
    writer.write('/capsubot/schedule', bytes(serialize_message(schedule)), 10 * 10 ** 9)
    for k in range(count):
        tracking = Tracking(housing=0.001 * k, core=0.0)
        tracking.header.stamp.sec, tracking.header.stamp.nanosec = divmod(10 * 10 ** 9 + k * 10 ** 7, 10 ** 9)
        writer.write('/capsubot/tracking', bytes(serialize_message(tracking)), 10 * 10 ** 9 + k * 10 ** 7)
    return writer


def test_analyze_and_play_refuse_what_cannot_be_read_and_warn_about_an_unclosed_bag(tmp_path):
    writer = _bag_with_tracking(tmp_path / 'live')
    killed_bytes = writer.files[0].read_bytes()  # what a SIGKILL would leave: whole records
    writer.close()
    killed = tmp_path / 'killed'
    killed.mkdir()
    (killed / 'killed_0.mcap').write_bytes(killed_bytes)
    truncated = tmp_path / 'truncated.mcap'
    whole = (tmp_path / 'live' / 'live_0.mcap').read_bytes()
    truncated.write_bytes(whole[:len(whole) * 2 // 3])
    random_file = tmp_path / 'random.mcap'
    random_file.write_bytes(os.urandom(5000))

    def run(*args):
        return subprocess.run([CAPSUBOT, *args], capture_output=True, text=True, timeout=120)

    for bad, reason in ((truncated, 'cut'), (random_file, 'not an MCAP file')):
        for command in (['analyze', str(bad), '--no-plots', '--no-model', '--out', str(tmp_path / 'out')],
                        ['play', str(bad)]):
            result = run(*command)
            assert result.returncode == 1, (command, result.stdout, result.stderr)
            assert reason in result.stderr and str(bad) in result.stderr, result.stderr
            assert 'Traceback' not in result.stderr, result.stderr
    assert not (tmp_path / 'out' / 'report.json').exists(), 'no partial results'

    result = run('analyze', str(killed), '--no-plots', '--no-model', '--json', '--out', str(tmp_path / 'out'))
    assert result.returncode == 0, result.stderr
    assert 'warning' in result.stderr and 'was not closed' in result.stderr
    report = json.loads(result.stdout)
    assert report['samples'] > 300
    [gaps] = report['recording']['stamp_gaps']
    assert gaps['topic'] == '/capsubot/tracking' and gaps['gap_count'] == 0
