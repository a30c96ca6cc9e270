"""sim_node's bulk CDR encoder against rclpy's own (de)serializer, the independent reader."""
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from capsubot_msgs.msg import CapsuleState, Tracking
from capsubot_sim.sample_encoding import STATE_FIELDS, TRACKING_FIELDS, HeaderedEncoder
from capsubot_sim.sampling import StateSamples, TrackingSamples

NS = 1_000_000_000


def state_samples(n: int) -> StateSamples:
    rng = np.random.default_rng(1)
    values = {name: rng.normal(size=n) for name in ('x', 'x_dot', 'xi', 'xi_dot', 'force', 'friction', 'voltage')}
    return StateSamples(time_ns=np.array([0, 5, NS - 1, 2 * NS + 7, 1_797_285_764_594_260_806][:n], dtype=np.int64),
                        stuck=np.array([True, False, True, False, True][:n]), **values)


@pytest.mark.parametrize('frame_id', ['', 'a', 'rail', 'abcdefg', 'abcdefgh', 'a_much_longer_frame_name'])
def test_states_decode_to_the_same_messages_rclpy_would_send(frame_id):
    samples = state_samples(5)
    encoded = HeaderedEncoder(frame_id, STATE_FIELDS).encode(samples)
    assert len(encoded) == 5
    for i, data in enumerate(encoded):
        msg = deserialize_message(data, CapsuleState)
        expected = CapsuleState()
        expected.header.frame_id = frame_id
        expected.header.stamp.sec, expected.header.stamp.nanosec = divmod(int(samples.time_ns[i]), NS)
        for name in ('x', 'x_dot', 'xi', 'xi_dot', 'force', 'friction', 'voltage'):
            setattr(expected, name, float(getattr(samples, name)[i]))
        expected.stuck = bool(samples.stuck[i])
        assert msg == expected
        assert len(data) == len(serialize_message(expected))


@pytest.mark.parametrize('frame_id', ['', 'rail', 'camera_frame'])
def test_tracking_decodes_to_the_same_messages(frame_id):
    samples = TrackingSamples(time_ns=np.array([3, NS + 4], dtype=np.int64), housing=np.array([0.1, -2.5]),
                              core=np.array([0.125, 7.0]))
    encoded = HeaderedEncoder(frame_id, TRACKING_FIELDS).encode(samples)
    decoded = [deserialize_message(data, Tracking) for data in encoded]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in decoded] == [(0, 3), (1, 4)]
    assert [(m.housing, m.core) for m in decoded] == [(0.1, 0.125), (-2.5, 7.0)]
    assert all(m.header.frame_id == frame_id for m in decoded)
    reference = serialize_message(decoded[1])
    assert encoded[1][:4] == reference[:4]  # the same encapsulation (CDR little endian)
    assert encoded[1][-16:] == reference[-16:]


def test_no_samples_no_messages():
    empty = TrackingSamples(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
    assert HeaderedEncoder('rail', TRACKING_FIELDS).encode(empty) == []
