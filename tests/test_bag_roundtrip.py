"""Issue 6 round trip: live topics of every suite message type and of standard ones, published
from this process to a `recorder` process, read back by rosbags and by mcap-ros2-support."""
from __future__ import annotations

import dataclasses
import importlib
import math
import time

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosidl_parser import definition as idl

from capsubot_bag import rosbag2, schemas
from support.processes import NodeProcess
from support.ros import client as ros_client_support

SUITE = ['CapsuleState', 'ControllerStatus', 'PwmCommand', 'SupplyState', 'Tracking', 'VoltageSchedule']
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TOPICS = {  # topic: (type, QoS of the publisher)
    **{f'/rt/suite/{name.lower()}': (f'capsubot_msgs/msg/{name}', QoSProfile(depth=50)) for name in SUITE},
    '/rt/tracking_be': ('capsubot_msgs/msg/Tracking', qos_profile_sensor_data),
    '/rt/schedule_latched': ('capsubot_msgs/msg/VoltageSchedule', LATCHED),
    '/rt/cmd_vel': ('geometry_msgs/msg/Twist', QoSProfile(depth=50)),
    '/rt/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', QoSProfile(depth=50)),
    '/clock': ('rosgraph_msgs/msg/Clock', QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)),
    '/rt/imu': ('sensor_msgs/msg/Imu', QoSProfile(depth=50)),
    '/rt/joint_state': ('sensor_msgs/msg/JointState', QoSProfile(depth=50)),
    '/rt/string': ('std_msgs/msg/String', QoSProfile(depth=50)),
}
COUNT = 25
LATE_TOPIC = '/rt/late'


def message_class(type_name):
    package, namespace, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def _value(slot, seed: int, depth: int = 0):
    """A value of a rosidl slot type that depends on seed (arrays and nesting included)."""
    if isinstance(slot, idl.Array):
        return [_value(slot.value_type, seed + i, depth) for i in range(slot.size)]
    if isinstance(slot, (idl.UnboundedSequence, idl.BoundedSequence)):
        return [_value(slot.value_type, seed + i, depth) for i in range(seed % 4 + 1)]
    if isinstance(slot, (idl.UnboundedString, idl.BoundedString, idl.UnboundedWString)):
        return f'text {seed} äß'
    if isinstance(slot, idl.NamespacedType):
        return _fill(message_class('/'.join(slot.namespaced_name()))(), seed, depth + 1)
    kind = slot.typename
    if kind in ('double', 'float'):
        return seed * 0.25 - 3.5
    if kind == 'boolean':
        return seed % 2 == 1
    if kind == 'octet':  # below 128: rosbags reads `byte` as signed
        return bytes([(seed * 7) % 128])
    if kind in ('uint8', 'char'):
        return (seed * 7) % 256
    if kind.startswith('uint'):
        return seed * 3 + 1
    if kind.startswith('int'):
        return seed * 3 - 5
    raise AssertionError(f'no test value for {kind}')


def _fill(message, seed: int, depth: int = 0):
    for index, (name, slot) in enumerate(zip(message.get_fields_and_field_types(), message.SLOT_TYPES, strict=False)):
        value = _value(slot, seed + index, depth)
        if isinstance(slot, (idl.UnboundedSequence, idl.Array)) and getattr(slot.value_type, 'typename', '') == 'octet':
            value = b''.join(value)
        setattr(message, name, value)
    return message


def _plain(value):
    """rclpy, rosbags and mcap-ros2-support messages as the same plain data."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {k: _plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):  # rosbags; ROS field names are lower case, constants upper
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name.islower() and not f.name.startswith('__')}
    if hasattr(value, '__slots__') and not isinstance(value, (str, bytes)):
        return {k: _plain(getattr(value, k)) for k in value.__slots__}
    if isinstance(value, (bytes, bytearray)):  # rclpy gives a `byte` as one-byte bytes
        return value[0] if len(value) == 1 else list(value)
    if hasattr(value, 'tolist'):
        return _plain(value.tolist())
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return [_plain(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return 'nan'
    return value


def _difference(got, want, path='') -> str | None:
    """Where two plain values first differ, or None."""
    if isinstance(want, dict) and isinstance(got, dict):
        if got.keys() != want.keys():
            return f'{path}: fields {sorted(got)} != {sorted(want)}'
        return next((d for k in want if (d := _difference(got[k], want[k], f'{path}.{k}'))), None)
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            return f'{path}: {len(got)} items != {len(want)}'
        return next((d for i, (g, w) in enumerate(zip(got, want, strict=False))
                     if (d := _difference(g, w, f'{path}[{i}]'))), None)
    return None if got == want and type(got) is type(want) or got == want else f'{path}: {got!r} != {want!r}'


def _assert_same(got: dict, want: dict, reader: str) -> None:
    assert set(got) == set(want), reader
    for topic in want:
        difference = _difference(got[topic], want[topic], topic)
        assert difference is None, f'{reader}: {difference}'


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Publish COUNT messages on every topic to a recorder; returns (bag, published)."""
    tmp_path = tmp_path_factory.mktemp('roundtrip')
    with ros_client_support.TestClient('roundtrip_client') as ros_client:
        return _record(tmp_path, ros_client)


def _record(tmp_path, ros_client):
    publishers = {topic: ros_client.publisher(message_class(t), topic, qos) for topic, (t, qos) in TOPICS.items()}
    published = {topic: [] for topic in TOPICS}
    latched = _fill(message_class(TOPICS['/rt/schedule_latched'][0])(), 99)
    publishers['/rt/schedule_latched'].publish(latched)  # before the recorder exists
    published['/rt/schedule_latched'].append(latched)
    bag = tmp_path / 'bag'
    recorder = NodeProcess.node('capsubot_bag', 'recorder', tmp_path, parameters={
        'output': str(bag), 'regex': '^/(rt/|clock$)', 'discovery_interval': 0.05})
    with recorder:
        for publisher in publishers.values():
            ros_client.wait_for_subscribers(publisher, timeout=30.0)
        late = ros_client.publisher(message_class('std_msgs/msg/String'), LATE_TOPIC, 10)
        for i in range(COUNT):
            for topic, (type_name, _) in TOPICS.items():
                if topic == '/rt/schedule_latched':
                    continue
                message = _fill(message_class(type_name)(), i)
                publishers[topic].publish(message)
                published[topic].append(message)
            time.sleep(0.004)
        ros_client.wait_for_subscribers(late, timeout=30.0)  # found by periodic discovery
        late_message = message_class('std_msgs/msg/String')(data='appeared later')
        late.publish(late_message)
        published[LATE_TOPIC] = [late_message]
        time.sleep(1.0)
        assert recorder.stop() == 0, recorder.output()
    log = recorder.output()
    assert 'dropped 0' in log, log
    return bag, published


def test_every_message_reads_back_equal_with_two_readers(recorded):
    bag, published = recorded
    expected = {topic: [_plain(m) for m in messages] for topic, messages in published.items()}

    with AnyReader([bag]) as reader:  # rosbags, types from the schemas in the bag
        got, native = {}, {}
        for connection, _, data in reader.messages():
            got.setdefault(connection.topic, []).append(_plain(reader.deserialize(data, connection.msgtype)))
            native.setdefault(connection.topic, []).append(
                _plain(deserialize_message(bytes(data), message_class(connection.msgtype))))
    # The stored bytes are the CDR that DDS carried; rclpy reads them back as published too
    # (the padding bytes CDR leaves between fields are unspecified, so bytes are not compared).
    _assert_same(native, expected, 'rclpy')
    _assert_same(got, expected, 'rosbags')

    decoded = {}
    for file in rosbag2.bag_files(bag):
        with open(file, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, value in reader.iter_decoded_messages(log_time_order=True):
                decoded.setdefault(channel.topic, []).append(_plain(value))
    _assert_same(decoded, expected, 'mcap-ros2-support')


def test_schemas_hold_every_dependency_and_hash_like_rosidl(recorded):
    bag, _ = recorded
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        summary = make_reader(stream).get_summary()
    types = {schema.name: schema for schema in summary.schemas.values()}
    assert set(types) == {t for t, _ in TOPICS.values()} | {'std_msgs/msg/String'}
    for name, schema in types.items():
        text = schema.data.decode()
        assert schema.encoding == 'ros2msg' and text == schemas.message_definition(name)
        store = get_typestore(Stores.EMPTY)
        parts = text.split('\n' + '=' * 80 + '\n')
        found = get_types_from_msg(parts[0], name)
        for part in parts[1:]:
            head, body = part.split('\n', 1)
            package, short = head[len('MSG: '):].split('/')
            found.update(get_types_from_msg(body, f'{package}/msg/{short}'))
        store.register(found)
        assert store.hash_rihs01(name) == schemas.type_hash(name), name
    for channel in summary.channels.values():
        assert channel.metadata['topic_type_hash'] == schemas.type_hash(summary.schemas[channel.schema_id].name)
    assert 'MSG: std_msgs/Header' in types['capsubot_msgs/msg/VoltageSchedule'].data.decode()
    assert 'MSG: builtin_interfaces/Time' in types['capsubot_msgs/msg/VoltageSchedule'].data.decode()
    assert 'MSG: diagnostic_msgs/KeyValue' in types['diagnostic_msgs/msg/DiagnosticArray'].data.decode()


def test_metadata_yaml_parses_and_matches_the_recording(recorded):
    bag, published = recorded
    information = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert information['version'] == 9 and information['storage_identifier'] == 'mcap'
    assert information['ros_distro'] == 'jazzy'
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        summary = make_reader(stream).get_summary()
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    topics = {t['topic_metadata']['name']: t for t in information['topics_with_message_count']}
    assert {name: t['message_count'] for name, t in topics.items()} == counts == {
        topic: len(messages) for topic, messages in published.items()}
    assert information['message_count'] == summary.statistics.message_count
    assert information['starting_time']['nanoseconds_since_epoch'] == summary.statistics.message_start_time
    qos = {name: t['topic_metadata']['offered_qos_profiles'][0] for name, t in topics.items()}
    assert qos['/rt/tracking_be']['reliability'] == 'best_effort'
    assert qos['/rt/schedule_latched']['durability'] == 'transient_local'
    assert qos['/rt/cmd_vel']['reliability'] == 'reliable' and qos['/clock']['reliability'] == 'best_effort'
    for name, topic in topics.items():
        assert topic['topic_metadata']['type'] == TOPICS.get(name, ('std_msgs/msg/String',))[0]
        assert topic['topic_metadata']['type_description_hash'].startswith('RIHS01_')
