"""Topic selection, QoS towards publishers, the intake (counting, time stamps) and the queued
writer thread of the recorder."""
import json
import threading
import time

import pytest

from capsubot_bag import recording, rosbag2

RELIABLE = rosbag2.qos_profile(history='unknown', depth=0)
BEST_EFFORT = rosbag2.qos_profile(history='unknown', depth=0, reliability='best_effort')
LATCHED = rosbag2.qos_profile(history='unknown', depth=0, durability='transient_local')


def test_no_filter_records_every_visible_topic():
    selection = recording.TopicSelection()
    assert selection.records_all
    assert selection.matches('/capsubot/tracking') and selection.matches('/clock')
    assert not selection.matches('/_hidden/topic') and not selection.matches('/srv/_service_event')


def test_names_regex_and_exclusions_combine():
    selection = recording.TopicSelection(['cmd_vel', '/a/b'], regex=r'^/capsubot/', exclude=r'state')
    assert not selection.records_all
    assert selection.matches('/cmd_vel') and selection.matches('/a/b')
    assert selection.matches('/capsubot/tracking')
    assert not selection.matches('/capsubot/state') and not selection.matches('/capsubot/supply_state')
    assert not selection.matches('/diagnostics')


def test_always_topics_pass_every_filter():
    selection = recording.TopicSelection(['/x'], exclude='.*', always=['/clock'])
    assert selection.matches('/clock') and not selection.matches('/x')


def test_bad_regular_expressions_name_the_field():
    with pytest.raises(ValueError, match='exclude'):
        recording.TopicSelection(exclude='(')
    with pytest.raises(ValueError, match='regex'):
        recording.TopicSelection(regex='[')


@pytest.mark.parametrize('offered, reliability, durability', [
    ([RELIABLE], 'reliable', 'volatile'),
    ([RELIABLE, BEST_EFFORT], 'best_effort', 'volatile'),
    ([LATCHED], 'reliable', 'transient_local'),
    ([LATCHED, RELIABLE], 'reliable', 'volatile'),
    ([], 'reliable', 'volatile'),
])
def test_subscription_qos_is_served_by_every_publisher(offered, reliability, durability):
    qos = recording.subscription_qos(offered)
    assert (qos['reliability'], qos['durability']) == (reliability, durability)
    assert qos['depth'] == recording.SUBSCRIPTION_DEPTH


def test_playback_qos_follows_the_recorded_publishers():
    assert recording.playback_qos([BEST_EFFORT])['reliability'] == 'best_effort'
    assert recording.playback_qos([BEST_EFFORT, RELIABLE])['reliability'] == 'reliable'
    latched = recording.playback_qos([rosbag2.qos_profile(depth=3, durability='transient_local')])
    assert (latched['durability'], latched['depth']) == ('transient_local', 3)
    assert recording.playback_qos([RELIABLE])['depth'] == recording.PLAYBACK_DEFAULT_DEPTH


def _topic(name='/chatter'):
    return rosbag2.TopicMetadata(name, 'std_msgs/msg/String', [RELIABLE])


def _string(typestore, text):
    return bytes(typestore.serialize_cdr(typestore.types['std_msgs/msg/String'](data=text), 'std_msgs/msg/String'))


def _clock(typestore, ns):
    sec, nanosec = divmod(ns, 10 ** 9)
    types = typestore.types
    message = types['rosgraph_msgs/msg/Clock'](clock=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec))
    return bytes(typestore.serialize_cdr(message, 'rosgraph_msgs/msg/Clock'))


def _info(received, number=None, source=None):
    return {'source_timestamp': received - 1000 if source is None else source,
            'received_timestamp': received, 'publication_sequence_number': number,
            'reception_sequence_number': None}


def _texts(path, topic='/chatter'):
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    return [(m.log_time, m.publish_time, store.deserialize_cdr(m.data, 'std_msgs/msg/String').data)
            for m in rosbag2.read_messages(path, topics=[topic])]


def test_queued_writer_writes_everything_put_from_other_threads(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    counters = {name: writer.add_topic(_topic(name)) for name in ('/a', '/b')}

    def produce(name):
        for i in range(500):
            writer.put(counters[name], 1000 + i, _string(typestore, f'{name} {i}'))
    threads = [threading.Thread(target=produce, args=(name,)) for name in counters]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    information = writer.close()
    assert writer.totals() == {'received': 1000, 'written': 1000, 'dropped': 0}
    assert information['message_count'] == 1000
    assert [text for _, _, text in _texts(tmp_path / 'bag', '/a')] == [f'/a {i}' for i in range(500)]


def test_a_full_queue_drops_and_counts(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag'), max_queue=10)
    counters = writer.add_topic(_topic())  # the topic itself takes one place
    for i in range(25):  # the thread is not started yet: nothing leaves the queue
        writer.put(counters, 1_000 + i, _string(typestore, str(i)))
    writer.start()
    writer.close()
    assert (counters.received, counters.written, counters.dropped) == (25, 9, 16)
    assert counters.dropped_by_reason()['queue_full'] == 16
    information = rosbag2.read_metadata(tmp_path / 'bag')
    assert information['message_count'] == 9
    report = json.loads(information['custom_data'][recording.RECORDING_REPORT_KEY])
    [topic] = report['topics']
    assert (topic['received'], topic['written'], topic['dropped']) == (25, 9, 16)
    assert topic['dropped_by_reason']['queue_full'] == 16 and report['totals']['dropped'] == 16


def test_a_topic_without_schema_is_counted_as_dropped(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    counters = writer.add_topic(rosbag2.TopicMetadata('/odd', 'no_pkg/msg/Odd', []))
    writer.put(counters, 5, b'\x00\x01\x00\x00')
    writer.close()
    assert counters.dropped == 1 and counters.not_writable == 1 and counters.written == 0
    assert '/odd' in writer.topic_errors and writer.error is None


def test_flush_interval_puts_a_partial_chunk_on_disk(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag'), flush_interval=0.05).start()
    counters = writer.add_topic(_topic())
    writer.put(counters, 7, _string(typestore, 'early'))
    deadline = time.monotonic() + 10.0
    # The data is on disk while flush() returns; the counter goes up just after: wait for both.
    while not (writer.flushes and list(rosbag2.read_messages(tmp_path / 'bag'))) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert [m.log_time for m in rosbag2.read_messages(tmp_path / 'bag')] == [7]
    assert writer.flushes >= 1
    writer.close()


def test_invalid_writer_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match='max_queue'):
        recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag'), max_queue=0)
    with pytest.raises(ValueError, match='flush_interval'):
        recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag'), flush_interval=-1.0)


# -- the intake -------------------------------------------------------------------------

def test_intake_stamps_reception_and_source_times_in_reception_order(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    intake = recording.Intake(writer)
    a, b = writer.add_topic(_topic('/chatter')), writer.add_topic(_topic('/other'))
    taken = [(a, _string(typestore, 'second'), _info(2_000, 2, source=1_500)),
             (b, _string(typestore, 'other'), _info(1_500, 1)),
             (a, _string(typestore, 'first'), _info(1_000, 1, source=900))]
    intake.receive(taken, now_ns=5_000)
    writer.close()
    assert _texts(tmp_path / 'bag') == [(1_000, 900, 'first'), (2_000, 1_500, 'second')]
    assert a.max_delay_ns == 4_000 and a.dropped == 0


def test_gaps_in_publication_sequence_numbers_count_as_missed(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    intake = recording.Intake(writer)
    counters = writer.add_topic(_topic())
    numbers = [40, 41, 42, 45, 46, 50]  # the recorder matched at 40: 43, 44, 47-49 never came
    intake.receive([(counters, _string(typestore, str(n)), _info(1_000 + n, n)) for n in numbers], 10_000)
    writer.close()
    assert counters.received == 6 and counters.written == 6
    assert counters.missed_in_dds == 5 and counters.dropped == 5
    assert counters.sent_before_matching == 39, 'numbers 1-39 were sent before the recorder matched'


def test_a_message_re_sent_after_a_loss_is_counted_in_the_order_dds_delivered_it(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    intake = recording.Intake(writer)
    counters = writer.add_topic(_topic())
    # Taken in order 1, 2, 3, 4, but 3 was re-sent and received last: it is not lost.
    taken = [(counters, _string(typestore, str(n)), _info(received, n))
             for n, received in ((1, 1_000), (2, 2_000), (3, 9_000), (4, 4_000))]
    intake.receive(taken, 10_000)
    writer.close()
    assert counters.missed_in_dds == 0 and counters.sent_before_matching == 0
    assert [m.sequence for m in rosbag2.read_messages(tmp_path / 'bag')] == [1, 2, 4, 3], \
        'written in reception order, each with its publication number'


@pytest.mark.parametrize('numbers, missed', [
    ([1, 2, 3, 4], 0),
    ([10, 11, 13], 1),
    ([100, 1, 101, 2, 102, 3], 0),          # two publishers interleaved, nothing lost
    ([100, 1, 101, 3, 103, 4], 2),          # one lost from each
    ([5, 6, 1, 2, 7], 0),                   # a publisher starting late (its first number is 1)
    ([5, 6, 7, 7, 8, 8], 0),                # two publishers at the same count
])
def test_publisher_sequences(numbers, missed):
    sequences = recording.PublisherSequences()
    assert sum(sequences.missed(n) for n in numbers) == missed


def test_what_publishers_sent_before_their_first_arrival_is_counted_apart():
    sequences = recording.PublisherSequences()
    for number in (4, 5, 6, 1, 2, 7):  # one publisher matched at its 4th message, one from its 1st
        assert sequences.missed(number) == 0
    assert sequences.before_first == 3


def test_simulated_time_holds_messages_until_the_first_clock(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    intake = recording.Intake(writer, simulated=True)
    chatter = writer.add_topic(_topic())
    clock = writer.add_topic(rosbag2.TopicMetadata('/clock', 'rosgraph_msgs/msg/Clock', [BEST_EFFORT]))
    t0 = 1_700_000_000_000_000_000  # wall clock of the receptions
    intake.receive([(chatter, _string(typestore, 'early'), _info(t0))], t0)
    intake.receive([(chatter, _string(typestore, 'early too'), _info(t0 + 10))], t0 + 10)
    assert intake.held == 2 and intake.now_ns is None
    intake.receive([(clock, _clock(typestore, 500 * 10 ** 9), _info(t0 + 20)),
                    (chatter, _string(typestore, 'after'), _info(t0 + 40)),
                    (clock, _clock(typestore, 501 * 10 ** 9), _info(t0 + 30))], t0 + 50)
    writer.close()
    assert [(t, text) for t, _, text in _texts(tmp_path / 'bag')] == [
        (500 * 10 ** 9, 'early'), (500 * 10 ** 9, 'early too'), (501 * 10 ** 9, 'after')]
    assert [m.log_time for m in rosbag2.read_messages(tmp_path / 'bag', topics=['/clock'])] == [
        500 * 10 ** 9, 501 * 10 ** 9]
    assert min(m.log_time for m in rosbag2.read_messages(tmp_path / 'bag')) == 500 * 10 ** 9
    report = json.loads(rosbag2.read_metadata(tmp_path / 'bag')['custom_data'][recording.RECORDING_REPORT_KEY])
    assert report['log_time'] == 'simulated' and report['first_clock_ns'] == 500 * 10 ** 9
    assert report['stamped_at_first_clock'] == 2 and report['totals']['dropped'] == 0


def test_without_any_clock_held_messages_are_counted_not_written(tmp_path, typestore):
    writer = recording.QueuedBagWriter(rosbag2.BagWriter(tmp_path / 'bag')).start()
    intake = recording.Intake(writer, simulated=True)
    chatter = writer.add_topic(_topic())
    intake.receive([(chatter, _string(typestore, str(i)), _info(1_000 + i)) for i in range(3)], 2_000)
    writer.close()
    assert chatter.no_clock == 3 and chatter.written == 0 and chatter.dropped == 3
    assert rosbag2.read_metadata(tmp_path / 'bag')['message_count'] == 0


def test_declared_topics_parse_and_bad_ones_are_named():
    [cmd, schedule] = recording.parse_declared_topics([
        '/cmd_vel geometry_msgs/msg/Twist reliable volatile',
        'capsubot/schedule capsubot_msgs/msg/VoltageSchedule reliable transient_local', ''])
    assert (cmd.name, cmd.type, cmd.reliability, cmd.durability) == (
        '/cmd_vel', 'geometry_msgs/msg/Twist', 'reliable', 'volatile')
    assert schedule.name == '/capsubot/schedule'
    assert recording.subscription_qos([schedule.offered_qos()])['durability'] == 'transient_local'
    assert schedule.offered_qos()['history'] == 'unknown'
    with pytest.raises(ValueError, match="'/x std_msgs/msg/String'"):
        recording.parse_declared_topics(['/x std_msgs/msg/String'])
    with pytest.raises(ValueError, match='reliability'):
        recording.parse_declared_topics(['/x std_msgs/msg/String sometimes volatile'])
    with pytest.raises(ValueError, match='durability'):
        recording.parse_declared_topics(['/x std_msgs/msg/String reliable forever'])
    with pytest.raises(ValueError, match='more than once'):
        recording.parse_declared_topics(['/x a/msg/B reliable volatile', '/x a/msg/B reliable volatile'])


def test_incompatible_publishers_are_recognised():
    reliable = recording.subscription_qos([RELIABLE])
    latched = recording.subscription_qos([LATCHED])
    assert recording.incompatibility(BEST_EFFORT, reliable) == 'best_effort'
    assert recording.incompatibility(RELIABLE, reliable) == ''
    assert recording.incompatibility(RELIABLE, latched) == 'volatile'
    assert recording.incompatibility(BEST_EFFORT, recording.subscription_qos([BEST_EFFORT])) == ''


def test_relative_names_are_the_recorders_namespace():
    assert recording.normalize_topic('cmd_vel') == '/cmd_vel'
    assert recording.normalize_topic('cmd_vel', '/a') == '/a/cmd_vel'
    assert recording.normalize_topic('/clock', '/a') == '/clock'
    [declared] = recording.parse_declared_topics(
        ['capsubot/state capsubot_msgs/msg/CapsuleState reliable volatile'], '/rail1')
    assert declared.name == '/rail1/capsubot/state'
    selection = recording.TopicSelection(['cmd_vel', '/diagnostics'], namespace='/a')
    assert selection.matches('/a/cmd_vel') and selection.matches('/diagnostics')
    assert not selection.matches('/cmd_vel') and not selection.matches('/b/cmd_vel')


def test_the_player_protects_command_and_driver_topics_in_any_namespace():
    from capsubot_bag.player_node import protected
    for topic in ('/cmd_vel', '/a/cmd_vel', '/capsubot/pwm', '/rail1/capsubot/pwm',
                  '/a/capsubot/schedule', '/capsubot/supply_state', '/diagnostics',
                  '/driver_node/transition_event', '/a/driver_node/transition_event'):
        assert protected(topic), topic
    for topic in ('/a/capsubot/state', '/capsubot/tracking', '/my_cmd_vel', '/clock', '/rosout'):
        assert not protected(topic), topic


def test_what_a_best_effort_topic_loses_in_transport_is_expected_the_rest_is_not():
    clock = recording.TopicCounters('/clock', 'rosgraph_msgs/msg/Clock', missed_in_dds=12, queue_full=1,
                                    best_effort=True)
    assert (clock.dropped, clock.expected_losses, clock.unexpected_drops) == (13, 12, 1)
    schedule = recording.TopicCounters('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule', missed_in_dds=2)
    assert (schedule.expected_losses, schedule.unexpected_drops) == (0, 2)
    assert clock.as_dict()['best_effort'] is True and schedule.as_dict()['best_effort'] is False
