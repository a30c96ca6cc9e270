"""Synthetic bags of sweeps with a known V(tau), written with the product's BagWriter and serialized
by an independent CDR serializer (rosbags), for the unit tests of capsubot_bag and
capsubot_calibration; their conftest.py imports the fixtures `typestore` and `synthetic_sweep`."""
from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from capsubot_bag import rosbag2, schemas

TRACKING = 'capsubot_msgs/msg/Tracking'
SCHEDULE = 'capsubot_msgs/msg/VoltageSchedule'
SWEEP_DUTIES = tuple(np.round(np.arange(0.1, 0.901, 0.05), 3))
"""The duties of a synthetic sweep: 0.1 to 0.9 in steps of 0.05."""


def typestore_from_schemas(*type_names: str):
    """A rosbags typestore built from our ros2msg schema texts (so it also checks them)."""
    store = get_typestore(Stores.EMPTY)
    types = {}
    for name in type_names:
        parts = schemas.message_definition(name).split('\n' + schemas.SEPARATOR + '\n')
        types.update(get_types_from_msg(parts[0], name))
        for part in parts[1:]:
            head, body = part.split('\n', 1)
            package, type_name = head[len('MSG: '):].split('/')
            types.update(get_types_from_msg(body, f'{package}/msg/{type_name}'))
    store.register(types)
    return store


@pytest.fixture(scope='session')
def typestore():
    return typestore_from_schemas(TRACKING, SCHEDULE, 'capsubot_msgs/msg/PwmCommand', 'capsubot_msgs/msg/CapsuleState',
                                  'std_msgs/msg/String', 'geometry_msgs/msg/Twist',
                                  'diagnostic_msgs/msg/DiagnosticArray', 'rosgraph_msgs/msg/Clock')


class SyntheticSweep:
    """Writes a bag of a duty sweep with known V(tau) = A sin(pi (tau - tau_c) / omega_s)."""

    def __init__(self, store, *, amplitude=0.01, tau_c=0.52, omega_s=0.35, period=0.1,
                 duties=SWEEP_DUTIES, dwell=2.0, rate=200.0,
                 noise=2e-5, wobble=1e-4, seed=1, voltage=12.0):
        self.store = store
        self.true = {'A': amplitude, 'tau_c': tau_c, 'omega_s': omega_s}
        self.period = period
        self.duties = list(duties)
        self.dwell = dwell
        self.rate = rate
        self.noise = noise
        self.wobble = wobble
        self.rng = np.random.default_rng(seed)
        self.voltage = voltage

    def velocity(self, duty: float) -> float:
        return self.true['A'] * math.sin(math.pi * (duty - self.true['tau_c']) / self.true['omega_s'])

    def _stamp(self, t: float):
        sec = math.floor(t)
        return self.store.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=int(round((t - sec) * 1e9)))

    def _header(self, t: float):
        return self.store.types['std_msgs/msg/Header'](stamp=self._stamp(t), frame_id='rail')

    def schedule(self, t: float, sequence: int, duty: float, enabled: bool = True):
        steps = int(round(self.period / 0.001))
        on = int(round(duty * steps))
        voltages = np.array([self.voltage] * on + [0.0] * (steps - on)) if enabled else np.array([])
        return self.store.types[SCHEDULE](
            header=self._header(t), sequence=sequence, start_time=self._stamp(t), step=0.001,
            voltages=voltages, output_enabled=enabled, requested_period=self.period,
            requested_duty=duty, amplitude=self.voltage if enabled else 0.0, period=self.period,
            duty=duty, on_steps=on, reason='command' if enabled else 'stop')

    def write(self, path, start: float = 1000.0, stop_after: float = 1.0, namespace: str = '') -> None:
        """Sweep from `start` (s), each duty for `dwell`, then a stop for `stop_after` s (the
        topics of the robot in `namespace`, e.g. '/a')."""
        t, x, sequence = start, 0.0, 0
        tracking, schedule = f'{namespace}/capsubot/tracking', f'{namespace}/capsubot/schedule'
        with rosbag2.BagWriter(path, chunk_size=64 * 1024) as bag:
            bag.add_topic(rosbag2.TopicMetadata(tracking, TRACKING,
                                                [rosbag2.qos_profile(reliability='best_effort')]))
            bag.add_topic(rosbag2.TopicMetadata(schedule, SCHEDULE,
                                                [rosbag2.qos_profile(durability='transient_local', depth=1)]))
            segments = [(d, True, self.dwell) for d in self.duties] + [(0.5, False, stop_after)]
            for duty, enabled, length in segments:
                sequence += 1
                bag.write(schedule,
                          bytes(self.store.serialize_cdr(self.schedule(t, sequence, duty, enabled), SCHEDULE)),
                          int(t * 1e9))
                v = self.velocity(duty) if enabled else 0.0
                for k in range(int(round(length * self.rate))):
                    dt = k / self.rate
                    wobble = self.wobble * math.sin(2 * math.pi * dt / self.period) if enabled else 0.0
                    position = x + v * dt + wobble + self.rng.normal(0.0, self.noise)
                    message = self.store.types[TRACKING](header=self._header(t + dt), housing=position,
                                                         core=position + 0.01)
                    bag.write(tracking, bytes(self.store.serialize_cdr(message, TRACKING)),
                              int((t + dt) * 1e9))
                x += v * length
                t += length


@pytest.fixture
def synthetic_sweep(typestore):
    """Factory: synthetic_sweep(**options) -> SyntheticSweep."""
    return lambda **options: SyntheticSweep(typestore, **options)
