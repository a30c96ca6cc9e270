"""The rosbag2 MCAP writer, read back by independent readers (rosbags, mcap + mcap-ros2-support)."""
from __future__ import annotations

import dataclasses
import pathlib

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from capsubot_bag import rosbag2, schemas
from capsubot_bag.rosbag2.metadata import TIME_MAX
from capsubot_bag.rosbag2.scanner import MCAP_MAGIC

T0 = 1_700_000_000_000_000_000
STRING = 'std_msgs/msg/String'
TWIST = 'geometry_msgs/msg/Twist'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
BEST_EFFORT = rosbag2.qos_profile(history='unknown', depth=0, reliability='best_effort')
LATCHED = rosbag2.qos_profile(depth=1, durability='transient_local')


def _messages(typestore, count: int):
    """(topic, type, log time, rosbags message) of three topics, interleaved."""
    types = typestore.types
    out = []
    for i in range(count):
        out.append(('/chatter', STRING, T0 + 10_000_000 * i, types[STRING](data=f'hello {i} ü')))
        twist = types[TWIST](linear=types['geometry_msgs/msg/Vector3'](x=0.1 * i, y=-1.0, z=2.5),
                             angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=float(i)))
        out.append(('/cmd_vel', TWIST, T0 + 10_000_000 * i + 1, twist))
        if i % 10 == 0:
            status = types['diagnostic_msgs/msg/DiagnosticStatus'](
                level=1, name='driver', message=f'ok {i}', hardware_id='sim',
                values=[types['diagnostic_msgs/msg/KeyValue'](key='k', value=str(i))])
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=i, nanosec=7), frame_id='base')
            out.append(('/diagnostics', DIAGNOSTICS, T0 + 10_000_000 * i + 2,
                        types[DIAGNOSTICS](header=header, status=[status])))
    return out


def _write(path, typestore, count=200, **options) -> list:
    messages = _messages(typestore, count)
    with rosbag2.BagWriter(path, **options) as bag:
        bag.add_topic(rosbag2.TopicMetadata('/chatter', STRING, [rosbag2.qos_profile()]))
        bag.add_topic(rosbag2.TopicMetadata('/cmd_vel', TWIST, [BEST_EFFORT]))
        bag.add_topic(rosbag2.TopicMetadata('/diagnostics', DIAGNOSTICS, [LATCHED]))
        bag.add_topic(rosbag2.TopicMetadata('/silent', STRING, [rosbag2.qos_profile()]))
        for topic, type_name, stamp, message in messages:
            bag.write(topic, bytes(typestore.serialize_cdr(message, type_name)), stamp)
    return messages


def _plain(value):
    """Messages of either reader as plain data, to compare them field by field."""
    if dataclasses.is_dataclass(value):  # rosbags; ROS field names are lower case, constants upper
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name.islower() and not f.name.startswith('__')}
    if hasattr(value, '__slots__') and not isinstance(value, (str, bytes)):
        return {k: _plain(getattr(value, k)) for k in value.__slots__}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def test_closed_bag_reads_back_the_same_with_rosbags_and_mcap_ros2(tmp_path, typestore):
    bag = tmp_path / 'bag'
    written = _write(bag, typestore, chunk_size=4096)
    expected = {}
    for topic, _, stamp, message in written:
        expected.setdefault(topic, []).append((stamp, _plain(message)))

    with AnyReader([bag]) as reader:  # its types come from the schemas stored in the bag
        got = {}
        for connection, stamp, raw in reader.messages():
            got.setdefault(connection.topic, []).append(
                (stamp, _plain(reader.deserialize(raw, connection.msgtype))))
    assert got == expected

    decoded = {}
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        for _, channel, message, value in make_reader(
                stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=True):
            decoded.setdefault(channel.topic, []).append((message.log_time, _plain(value)))
    assert decoded == expected


def test_file_layout_is_what_rosbag2_writes(tmp_path, typestore):
    bag = tmp_path / 'bag'
    _write(bag, typestore, chunk_size=4096)
    assert sorted(p.name for p in bag.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        records = list(reader.iter_metadata())
    assert header.profile == 'ros2' and header.library
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        STRING: 'ros2msg', TWIST: 'ros2msg', DIAGNOSTICS: 'ros2msg'}
    for schema in summary.schemas.values():
        assert schema.data.decode() == schemas.message_definition(schema.name)
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {'/chatter', '/cmd_vel', '/diagnostics', '/silent'}, \
        'a topic without messages is listed, as rosbag2 lists it'
    assert summary.statistics.channel_message_counts.get(
        next(i for i, c in summary.channels.items() if c.topic == '/silent'), 0) == 0
    for channel in channels.values():
        assert channel.message_encoding == 'cdr'
        assert channel.metadata['topic_type_hash'] == schemas.type_hash(summary.schemas[channel.schema_id].name)
    assert yaml.safe_load(channels['/cmd_vel'].metadata['offered_qos_profiles']) == [BEST_EFFORT]
    assert yaml.safe_load(channels['/diagnostics'].metadata['offered_qos_profiles']) == [LATCHED]
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert len(summary.chunk_indexes) > 3
    assert all(c.message_index_length > 0 for c in summary.chunk_indexes)
    assert [r.name for r in records] == ['rosbag2', 'rosbag2'], 'one at open, one at close'
    assert all(r.metadata['ROS_DISTRO'] == 'jazzy' for r in records)
    at_open = yaml.safe_load(records[0].metadata['serialized_metadata'])
    assert (at_open['version'], at_open['message_count'], at_open['topics_with_message_count']) == (9, 0, [])
    assert at_open['starting_time']['nanoseconds_since_epoch'] == TIME_MAX
    assert at_open['relative_file_paths'] == ['bag_0.mcap']
    serialized = yaml.safe_load(records[-1].metadata['serialized_metadata'])
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert serialized == metadata
    statistics = summary.statistics
    assert metadata['message_count'] == statistics.message_count == 420
    assert metadata['starting_time']['nanoseconds_since_epoch'] == statistics.message_start_time == T0
    assert metadata['duration']['nanoseconds'] == statistics.message_end_time - statistics.message_start_time


def test_metadata_yaml_is_version_9_and_matches_the_file(tmp_path, typestore):
    bag = tmp_path / 'bag'
    _write(bag, typestore)
    information = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert list(information) == [
        'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode', 'relative_file_paths',
        'files', 'custom_data', 'ros_distro']
    assert information['version'] == 9 and information['storage_identifier'] == 'mcap'
    assert information['compression_format'] == '' and information['compression_mode'] == ''
    assert information['ros_distro'] == 'jazzy' and information['custom_data'] is None
    assert information['relative_file_paths'] == ['bag_0.mcap']
    text = (bag / 'metadata.yaml').read_text()
    assert '  compression_format: ""\n  compression_mode: ""\n' in text, 'empty strings as yaml-cpp writes them'
    assert '  custom_data: ~\n  ros_distro: jazzy\n' in text
    assert '\n  topics_with_message_count:\n    - topic_metadata:\n        name: /chatter\n' in text
    topics = {t['topic_metadata']['name']: t for t in information['topics_with_message_count']}
    assert {name: t['message_count'] for name, t in topics.items()} == {
        '/chatter': 200, '/cmd_vel': 200, '/diagnostics': 20, '/silent': 0}
    cmd_vel = topics['/cmd_vel']['topic_metadata']
    assert cmd_vel == {'name': '/cmd_vel', 'type': TWIST, 'serialization_format': 'cdr',
                       'offered_qos_profiles': [BEST_EFFORT],
                       'type_description_hash': schemas.type_hash(TWIST)}
    [file_entry] = information['files']
    assert file_entry['path'] == 'bag_0.mcap' and file_entry['message_count'] == 420
    reader = Rosbag2Reader(bag)  # rosbags parses metadata.yaml on its own
    reader.open()
    try:
        assert reader.message_count == 420
        assert {c.topic: c.msgcount for c in reader.connections} == {
            '/chatter': 200, '/cmd_vel': 200, '/diagnostics': 20, '/silent': 0}
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert qos['/cmd_vel'].reliability.name == 'BEST_EFFORT'
        assert qos['/diagnostics'].durability.name == 'TRANSIENT_LOCAL'
    finally:
        reader.close()


@pytest.mark.parametrize('options, files', [({'max_bag_size': 4096, 'chunk_size': 1024}, 3),
                                            ({'max_bag_duration': 0.5}, 4)])
def test_split_files_are_each_complete_and_together_hold_everything(tmp_path, typestore, options, files):
    bag = tmp_path / 'split'
    written = _write(bag, typestore, **options)
    paths = sorted(bag.glob('*.mcap'), key=lambda p: int(p.stem.rsplit('_', 1)[1]))
    assert len(paths) >= files
    assert [p.name for p in paths] == [f'split_{i}.mcap' for i in range(len(paths))]
    assert all(rosbag2.has_summary(p) for p in paths)
    information = rosbag2.read_metadata(bag)
    assert information['relative_file_paths'] == [p.name for p in paths]
    assert sum(f['message_count'] for f in information['files']) == information['message_count'] == len(written)
    read = [(m.topic, m.log_time) for m in rosbag2.read_messages(bag)]
    assert read == [(topic, stamp) for topic, _, stamp, _ in written]
    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == len(written)


def _killed(tmp_path, typestore, chunk_size=2048):
    """What a hard kill leaves: the bytes the writer had handed to the OS, and the messages."""
    messages = _messages(typestore, 200)
    bag = rosbag2.BagWriter(tmp_path / 'live', chunk_size=chunk_size).open()
    bag.add_topic(rosbag2.TopicMetadata('/chatter', STRING, [rosbag2.qos_profile()]))
    bag.add_topic(rosbag2.TopicMetadata('/cmd_vel', TWIST, [BEST_EFFORT]))
    bag.add_topic(rosbag2.TopicMetadata('/diagnostics', DIAGNOSTICS, [LATCHED]))
    for topic, type_name, stamp, message in messages[:300]:
        bag.write(topic, bytes(typestore.serialize_cdr(message, type_name)), stamp)
    on_disk = bag.files[0].read_bytes()
    bag.close()
    return on_disk, [(topic, stamp) for topic, _, stamp, _ in messages[:300]]


def _bag_of(tmp_path, name, data) -> pathlib.Path:
    path = tmp_path / name
    path.mkdir()
    (path / f'{name}_0.mcap').write_bytes(data)
    return path


def test_a_killed_recording_reads_to_its_last_chunk_with_a_warning_and_recovers(tmp_path, typestore):
    on_disk, expected = _killed(tmp_path, typestore)
    assert len(on_disk) > 10_000
    killed = _bag_of(tmp_path, 'killed', on_disk)
    assert not rosbag2.has_summary(killed / 'killed_0.mcap')
    read = [(m.topic, m.log_time) for m in rosbag2.read_messages(killed)]
    assert read == expected[:len(read)], 'a prefix, in order, nothing altered'
    assert len(read) >= 300 - (2048 // 40 + 1), 'all but the chunk in progress'
    assert {t.name for t in rosbag2.read_topics(killed)} == {'/chatter', '/cmd_vel', '/diagnostics'}
    check = rosbag2.check_bag(killed)
    assert [f.closed for f in check.files] == [False] and check.files[0].messages == len(read)
    assert any('metadata.yaml' in w for w in check.warnings)
    assert any('was not closed' in w and 'capsubot recover' in w for w in check.warnings)

    information = rosbag2.recover(killed)
    assert information['message_count'] == len(read)
    assert rosbag2.check_bag(killed).warnings == []
    with AnyReader([killed]) as reader:
        assert [(c.topic, t) for c, t, _ in reader.messages()] == read


def test_a_file_cut_inside_a_record_is_an_error_and_recover_keeps_what_is_before(tmp_path, typestore):
    on_disk, expected = _killed(tmp_path, typestore)
    cut = _bag_of(tmp_path, 'cut', on_disk[:-700])
    with pytest.raises(rosbag2.DamagedFileError, match='ends inside a chunk record.*cut') as caught:
        list(rosbag2.read_messages(cut))
    assert caught.value.offset > 0 and 'capsubot recover' in str(caught.value)
    with pytest.raises(rosbag2.BagError):
        rosbag2.check_bag(cut)
    information = rosbag2.recover(cut)
    [report] = information['recovered']
    assert report['rewritten'] and 'cut' in report['damage']
    read = [(m.topic, m.log_time) for m in rosbag2.read_messages(cut)]
    assert read == expected[:len(read)] and len(read) == information['message_count'] > 200
    with AnyReader([cut]) as reader:
        assert reader.message_count == len(read)


def test_a_truncated_closed_file_is_an_error(tmp_path, typestore):
    bag = tmp_path / 'bag'
    _write(bag, typestore, chunk_size=4096)
    data = (bag / 'bag_0.mcap').read_bytes()
    truncated = _bag_of(tmp_path, 'truncated', data[:len(data) // 2 + 13])
    with pytest.raises(rosbag2.DamagedFileError, match='cut'):
        rosbag2.check_bag(truncated)
    with pytest.raises(rosbag2.DamagedFileError):
        list(rosbag2.read_messages(truncated))


@pytest.mark.parametrize('content, reason', [
    (b'', 'empty file'),
    (b'#!/bin/sh\necho not a bag\n' * 20, 'not an MCAP file'),
    (MCAP_MAGIC + bytes(range(256)) * 4, 'no MCAP record here|first record'),
])
def test_a_file_that_is_not_mcap_is_an_error(tmp_path, content, reason):
    path = tmp_path / 'random.mcap'
    path.write_bytes(content)
    for action in (lambda: rosbag2.check_bag(path), lambda: list(rosbag2.read_messages(path)),
                   lambda: rosbag2.read_topics(path)):
        with pytest.raises(rosbag2.DamagedFileError, match=reason):
            action()


def test_a_damaged_chunk_in_a_closed_file_is_an_error(tmp_path, typestore):
    bag = tmp_path / 'bag'
    _write(bag, typestore, chunk_size=4096)
    file = bag / 'bag_0.mcap'
    with open(file, 'rb') as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[2]
    data = bytearray(file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 8] = b'\xff' * 8
    file.write_bytes(bytes(data))
    assert rosbag2.has_summary(file)
    with pytest.raises(rosbag2.DamagedFileError, match='damaged data|CRC|decompress'):
        list(rosbag2.read_messages(bag))


def test_a_garbled_metadata_yaml_is_an_error(tmp_path, typestore):
    bag = tmp_path / 'bag'
    _write(bag, typestore, count=5)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    with pytest.raises(rosbag2.BagError, match='metadata.yaml is not valid YAML'):
        rosbag2.check_bag(bag)


def test_flush_puts_the_chunk_in_progress_on_disk(tmp_path, typestore):
    bag = rosbag2.BagWriter(tmp_path / 'bag').open()
    bag.add_topic(rosbag2.TopicMetadata('/chatter', STRING, [rosbag2.qos_profile()]))
    for i in range(5):
        bag.write('/chatter', bytes(typestore.serialize_cdr(typestore.types[STRING](data=str(i)), STRING)), T0 + i)
    assert list(rosbag2.read_messages(bag.path)) == [], 'header and metadata on disk, no chunk yet'
    bag.flush()
    assert [m.log_time for m in rosbag2.read_messages(bag.path)] == [T0 + i for i in range(5)]
    check = rosbag2.check_bag(bag.path)
    assert check.files[0].closed is False and check.being_written == [bag.files[0]]
    assert 'still being recorded' in check.still_open_error()
    bag.close()
    assert rosbag2.check_bag(bag.path).still_open_error() == ''


def test_a_bare_mcap_file_reads_like_a_bag(tmp_path, typestore):
    _write(tmp_path / 'bag', typestore, count=20)
    file = tmp_path / 'bag' / 'bag_0.mcap'
    assert rosbag2.bag_files(file) == [file]
    assert sum(1 for _ in rosbag2.read_messages(file, topics=['/cmd_vel'])) == 20
    later = [m.log_time for m in rosbag2.read_messages(file, start_time=T0 + 100_000_000)]
    assert later and min(later) >= T0 + 100_000_000


def test_bad_arguments_are_refused_and_change_nothing(tmp_path):
    with pytest.raises(ValueError, match='chunk_size'):
        rosbag2.BagWriter(tmp_path / 'a', chunk_size=0)
    with pytest.raises(ValueError, match='max_bag_size'):
        rosbag2.BagWriter(tmp_path / 'a', max_bag_size=100)
    with pytest.raises(ValueError, match='max_bag_duration'):
        rosbag2.BagWriter(tmp_path / 'a', max_bag_duration=-1.0)
    assert not (tmp_path / 'a').exists()
    (tmp_path / 'exists').mkdir()
    with pytest.raises(rosbag2.BagError, match='already exists'):
        rosbag2.BagWriter(tmp_path / 'exists').open()
    bag = rosbag2.BagWriter(tmp_path / 'b').open()
    with pytest.raises(rosbag2.BagError, match='not added'):
        bag.write('/nowhere', b'\x00\x01\x00\x00', T0)
    with pytest.raises(schemas.SchemaNotFoundError):
        bag.add_topic(rosbag2.TopicMetadata('/x', 'no_pkg/msg/Nothing'))
    with pytest.raises(ValueError, match='reliability'):
        rosbag2.qos_profile(reliability='sometimes')
    bag.close()
    assert rosbag2.read_metadata(tmp_path / 'b')['message_count'] == 0


def test_qos_of_older_metadata_versions_is_read_as_names():
    older = '- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n'
    [profile] = rosbag2.parse_qos_profiles(older)
    assert (profile['history'], profile['reliability'], profile['durability']) == (
        'keep_last', 'best_effort', 'transient_local')
    text = rosbag2.dump_qos_profiles([LATCHED, BEST_EFFORT])
    assert rosbag2.parse_qos_profiles(text) == [LATCHED, BEST_EFFORT]
    assert rosbag2.parse_qos_profiles('') == [] and rosbag2.dump_qos_profiles([]) == '[]'


def test_files_of_a_directory_come_in_split_order(tmp_path):
    bag = tmp_path / 'b'
    bag.mkdir()
    for index in (10, 2, 0, 1):
        (bag / f'b_{index}.mcap').write_bytes(b'')
    assert [p.name for p in rosbag2.bag_files(bag)] == ['b_0.mcap', 'b_1.mcap', 'b_2.mcap', 'b_10.mcap']
    with pytest.raises(rosbag2.BagError, match='neither'):
        rosbag2.bag_files(pathlib.Path(tmp_path / 'missing'))
