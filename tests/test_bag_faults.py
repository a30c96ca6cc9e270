"""Issue 6 fault tests: the recorder stopped by SIGTERM, or killed outright, mid-recording."""
from __future__ import annotations

import signal
import subprocess
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String

from capsubot_bag import rosbag2
from support.processes import NodeProcess, wait_for

TOPIC = '/fault/chatter'
TEXT = 'message {:05d} ' + 'x' * 20
STRING = get_typestore(Stores.ROS2_JAZZY)


def _texts(path) -> list[str]:
    return [STRING.deserialize_cdr(m.data, 'std_msgs/msg/String').data for m in rosbag2.read_messages(path)]


def _recorder(tmp_path, **parameters) -> NodeProcess:
    return NodeProcess.node('capsubot_bag', 'recorder', tmp_path, parameters={
        'output': str(tmp_path / 'bag'), 'topics': [TOPIC], 'discovery_interval': 0.05, **parameters})


def _received(ros_client) -> int:
    """Messages on TOPIC the recorder says it received, by its latest /diagnostics status."""
    counts = [int(kv.value) for m in ros_client.messages('/diagnostics') for s in m.status
              if s.name == 'capsubot_bag: recorder' for kv in s.values if kv.key == f'{TOPIC} received']
    return counts[-1] if counts else 0


def test_sigterm_while_messages_flow_closes_the_bag_whole(tmp_path, ros_client):
    publisher = ros_client.publisher(String, TOPIC, 100)
    ros_client.collect(DiagnosticArray, '/diagnostics', 50)
    stop = threading.Event()
    sent = []

    def publish():
        while not stop.is_set():
            sent.append(TEXT.format(len(sent)))
            publisher.publish(String(data=sent[-1]))
            time.sleep(0.002)

    with _recorder(tmp_path, storage_chunk_size=8192) as recorder:
        ros_client.wait_for_subscribers(publisher, timeout=30.0)
        thread = threading.Thread(target=publish)
        thread.start()
        try:
            # The recorder's own count, not what was sent: a loaded machine delays its intake.
            wait_for(lambda: _received(ros_client) > 300, 60.0, what='the recorder receiving 300 messages')
            recorder.send_signal(signal.SIGTERM)
            assert recorder.wait(30.0) == 0, recorder.output()
        finally:
            stop.set()
            thread.join()
    [file] = rosbag2.bag_files(tmp_path / 'bag')
    assert rosbag2.has_summary(file), 'summary, indexes and footer written'
    texts = _texts(tmp_path / 'bag')
    first = sent.index(texts[0])
    assert texts == sent[first:first + len(texts)], 'contiguous: nothing lost in between'
    assert len(texts) > 300
    with AnyReader([tmp_path / 'bag']) as reader:
        assert reader.message_count == len(texts)
    assert rosbag2.read_metadata(tmp_path / 'bag')['message_count'] == len(texts)
    assert 'dropped 0' in recorder.output()


def _publish_all(ros_client, tmp_path, recorder, count: int) -> list[str]:
    publisher = ros_client.publisher(String, TOPIC, 1000)
    ros_client.wait_for_subscribers(publisher, timeout=30.0)
    sent = [TEXT.format(i) for i in range(count)]
    for text in sent:
        publisher.publish(String(data=text))
        time.sleep(0.001)
    time.sleep(1.5)  # the recorder has received them all by now
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(10.0)
    return sent


def test_sigkill_loses_at_most_the_chunk_in_progress(tmp_path, ros_client):
    chunk_size = 4096
    with _recorder(tmp_path, storage_chunk_size=chunk_size, flush_interval=0.0) as recorder:
        sent = _publish_all(ros_client, tmp_path, recorder, 600)
    [file] = rosbag2.bag_files(tmp_path / 'bag')
    assert not rosbag2.has_summary(file) and not (tmp_path / 'bag' / 'metadata.yaml').exists()
    texts = _texts(tmp_path / 'bag')
    assert texts == sent[:len(texts)], 'what is read back is exactly what was sent, in order'
    record_size = 31 + 8 + len(sent[0]) + 1  # mcap message record + CDR of the string
    assert len(sent) - len(texts) <= chunk_size // record_size + 1
    assert len(texts) >= 500
    recovered = subprocess.run(['capsubot', 'recover', str(tmp_path / 'bag')],
                               capture_output=True, text=True, timeout=60)
    assert recovered.returncode == 0, recovered.stderr
    assert f'{len(texts)} messages' in recovered.stdout
    assert rosbag2.read_metadata(tmp_path / 'bag')['message_count'] == len(texts)
    with AnyReader([tmp_path / 'bag']) as reader:  # then every reader opens it
        assert reader.message_count == len(texts)


def test_sigkill_after_the_flush_interval_loses_nothing(tmp_path, ros_client):
    with _recorder(tmp_path, flush_interval=0.3) as recorder:
        sent = _publish_all(ros_client, tmp_path, recorder, 200)
    assert _texts(tmp_path / 'bag') == sent
