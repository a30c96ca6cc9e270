"""The bulk CDR encoding of the simulator's 1 kHz messages (no rclpy).

CapsuleState and Tracking are a std_msgs/Header and fixed-size fields; `HeaderedEncoder`
serializes a batch of samples as one numpy structured array, one slice of its bytes per
message, which sim_node publishes pre-serialized (Publisher.publish(bytes)). Tested against
rclpy's own serializer (tests/test_sim_node_encoding.py).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .simulator import NS_PER_S

# Encapsulation header of a CDR little-endian (XCDR1) serialized message.
CDR_LITTLE_ENDIAN = b'\x00\x01\x00\x00'
# Fields after the header, in message order (CapsuleState.msg, Tracking.msg).
STATE_FIELDS = (('x', '<f8'), ('x_dot', '<f8'), ('xi', '<f8'), ('xi_dot', '<f8'), ('force', '<f8'),
                ('friction', '<f8'), ('voltage', '<f8'), ('stuck', '?'))
TRACKING_FIELDS = (('housing', '<f8'), ('core', '<f8'))


class HeaderedEncoder:
    """Serializes samples as a message of a Header followed by fixed-size fields, in bulk.

    The messages published at 1 kHz (CapsuleState, Tracking) are a
    std_msgs/Header and float64/bool fields; their CDR encoding (XCDR1,
    little endian, as rmw_fastrtps writes it) is a fixed layout for a given
    frame_id, so a batch is one numpy structured array and each message a
    slice of its bytes, published with Publisher.publish(bytes). That skips
    building and converting a Python message per sample.
    fields: (message field name, numpy dtype '<f8' or '?') in message order;
    each name is an attribute of the sample arrays given to encode().
    """

    def __init__(self, frame_id: str, fields: Sequence[tuple[str, str]]):
        frame = frame_id.encode() + b'\0'
        header_size = 4 + 4 + 4 + len(frame)  # sec, nanosec, string length, characters
        layout = [('encapsulation', 'V4'), ('sec', '<i4'), ('nanosec', '<u4'), ('frame_length', '<u4'),
                  ('frame_id', f'S{len(frame)}')]
        padding = -header_size % 8  # a float64 after the header is 8-byte aligned
        if padding:
            layout.append(('padding', f'V{padding}'))
        self.fields = tuple(name for name, _ in fields)
        self.dtype = np.dtype(layout + list(fields))
        self._template = np.zeros(1, self.dtype)
        self._template['encapsulation'] = np.void(CDR_LITTLE_ENDIAN)
        self._template['frame_length'] = len(frame)
        self._template['frame_id'] = frame
        self._stride = self.dtype.itemsize

    def encode(self, samples) -> list[bytes]:
        """One serialized message per sample of samples.time_ns and the field arrays."""
        records = np.repeat(self._template, len(samples.time_ns))
        records['sec'], records['nanosec'] = np.divmod(samples.time_ns, NS_PER_S)
        for name in self.fields:
            records[name] = getattr(samples, name)
        data = records.tobytes()
        stride = self._stride
        return [data[i:i + stride] for i in range(0, len(data), stride)]
