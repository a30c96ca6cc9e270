"""Synthetic bags of sweeps with a known V(tau), written with the product's BagWriter and serialized
by an independent CDR serializer (rosbags), for the unit tests of capsubot_bag and
capsubot_calibration; their conftest.py imports the fixtures `typestore` and `synthetic_sweep`.

`SyntheticSweep.write` is a recorder that can lose messages on purpose: the schedules and
PWM commands it is told to drop (by their numbers) are not written, and its report in the
bag's metadata counts them as missed in DDS, as the recorder's own report would; with
`latch_at` the driver latches its output off there (supply_state and an off schedule).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from capsubot_bag import recording, rosbag2, schemas

TRACKING = 'capsubot_msgs/msg/Tracking'
SCHEDULE = 'capsubot_msgs/msg/VoltageSchedule'
PWM = 'capsubot_msgs/msg/PwmCommand'
SUPPLY_STATE = 'capsubot_msgs/msg/SupplyState'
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
    return typestore_from_schemas(TRACKING, SCHEDULE, PWM, SUPPLY_STATE, 'capsubot_msgs/msg/CapsuleState',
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

    def pwm(self, t: float, duty: float, amplitude: float):
        return self.store.types[PWM](header=self._header(t), period=self.period, duty=duty, amplitude=amplitude)

    def supply_state(self, t: float, state: str, stop_reason: str = ''):
        return self.store.types[SUPPLY_STATE](
            header=self._header(t), backend='sim', identity='sim', resource='', connected=True,
            output_enabled=state == 'active', running=state == 'active', state=state,
            voltage_setpoint=0.0, period=0.0, duty=0.0, schedule_sequence=0, measured_voltage=math.nan,
            measured_current=math.nan, fault='', stop_reason=stop_reason, last_rejection='',
            last_command_stamp=self._stamp(t))

    def write(self, path, start: float = 1000.0, stop_after: float = 1.0, namespace: str = '', *,
              dropped_schedules=(), pwm_rate: float = 0.0, dropped_commands=(),
              latch_at: float | None = None, reported_extra: int = 0) -> None:
        """Sweep from `start` (s), each duty for `dwell`, then a stop for `stop_after` s (the
        topics of the robot in `namespace`, e.g. '/a').

        dropped_schedules: schedule numbers (1 = the first duty) not written; pwm_rate: PWM
        commands re-sent at this rate (Hz) while each point is held (the sweep's keep-alive),
        numbered from 1 in the bag; dropped_commands: their numbers not written; latch_at: the
        driver latches the output off at this time (supply_state fault, an off schedule; the
        points after it are not driven); reported_extra: schedules the report counts lost
        beyond the dropped ones (lost where no number says). The metadata's recording report
        counts what was dropped as missed in DDS."""
        t, x, sequence = start, 0.0, 0
        tracking, schedule = f'{namespace}/capsubot/tracking', f'{namespace}/capsubot/schedule'
        pwm, supply = f'{namespace}/capsubot/pwm', f'{namespace}/capsubot/supply_state'
        dropped_schedules, dropped_commands = set(dropped_schedules), set(dropped_commands)
        command_number = 0
        held = None  # the position the robot stopped at once latched

        def serialized(message, type_name) -> bytes:
            return bytes(self.store.serialize_cdr(message, type_name))

        with rosbag2.BagWriter(path, chunk_size=64 * 1024) as bag:
            bag.add_topic(rosbag2.TopicMetadata(tracking, TRACKING,
                                                [rosbag2.qos_profile(reliability='best_effort')]))
            bag.add_topic(rosbag2.TopicMetadata(schedule, SCHEDULE,
                                                [rosbag2.qos_profile(durability='transient_local', depth=1)]))
            if pwm_rate:
                bag.add_topic(rosbag2.TopicMetadata(pwm, PWM, [rosbag2.qos_profile(depth=1000)]))
            if latch_at is not None:
                bag.add_topic(rosbag2.TopicMetadata(supply, SUPPLY_STATE,
                                                    [rosbag2.qos_profile(durability='transient_local')]))
                bag.write(supply, serialized(self.supply_state(t - 0.5, 'active'), SUPPLY_STATE),
                          int((t - 0.5) * 1e9))
            segments = [(d, True, self.dwell) for d in self.duties] + [(0.5, False, stop_after)]
            for duty, enabled, length in segments:
                if held is None:  # a latched driver emits no schedule until activated again
                    sequence += 1
                    if sequence not in dropped_schedules:
                        bag.write(schedule, serialized(self.schedule(t, sequence, duty, enabled), SCHEDULE),
                                  int(t * 1e9), sequence=sequence)
                    if pwm_rate and enabled:
                        for k in range(int(round(length * pwm_rate))):
                            command_number += 1
                            when = t + k / pwm_rate
                            if command_number not in dropped_commands:
                                bag.write(pwm, serialized(self.pwm(when, duty, self.voltage), PWM),
                                          int(when * 1e9), sequence=command_number)
                v = self.velocity(duty) if enabled else 0.0
                for k in range(int(round(length * self.rate))):
                    dt = k / self.rate
                    if latch_at is not None and held is None and t + dt >= latch_at:
                        held = x + v * dt
                        sequence += 1
                        state = self.supply_state(t + dt, 'fault', 'latched: watchdog: no command for 0.50 s')
                        bag.write(supply, serialized(state, SUPPLY_STATE), int((t + dt) * 1e9))
                        off = self.schedule(t + dt, sequence, duty, False)
                        off.reason = 'watchdog'
                        bag.write(schedule, serialized(off, SCHEDULE), int((t + dt) * 1e9), sequence=sequence)
                    if held is None:
                        wobble = self.wobble * math.sin(2 * math.pi * dt / self.period) if enabled else 0.0
                        position = x + v * dt + wobble
                    else:
                        position = held
                    message = self.store.types[TRACKING](
                        header=self._header(t + dt), housing=position + self.rng.normal(0.0, self.noise),
                        core=position + 0.01)
                    bag.write(tracking, serialized(message, TRACKING), int((t + dt) * 1e9))
                x = held if held is not None else x + v * length
                t += length
            bag.custom_data[recording.RECORDING_REPORT_KEY] = json.dumps(self._report(
                {schedule: len(dropped_schedules) + reported_extra, pwm: len(dropped_commands)}))

    @staticmethod
    def _report(missed: dict) -> dict:
        """A recorder's report (recording.QueuedBagWriter.report's form) with these losses."""
        topics = [{'topic': topic, 'type': '', 'received': 0, 'written': 0, 'dropped': lost,
                   'dropped_by_reason': {**dict.fromkeys(recording.DROP_REASONS, 0), 'missed_in_dds': lost},
                   'sent_before_matching': 0, 'best_effort': False} for topic, lost in missed.items()]
        return {'topics': topics, 'totals': {'received': 0, 'written': 0,
                                             'dropped': sum(missed.values())}, 'log_time': 'simulated'}


@pytest.fixture
def synthetic_sweep(typestore):
    """Factory: synthetic_sweep(**options) -> SyntheticSweep."""
    return lambda **options: SyntheticSweep(typestore, **options)
