"""`sim_node`: the programmable supply and the capsule robot, standing in for the hardware.

Executes the voltage schedules on /capsubot/schedule (what a supply backend
would execute) on the exact model and publishes what the robot would do:
/capsubot/state (CapsuleState, 1 kHz of simulated time by default) and
/capsubot/tracking (Tracking, 240 Hz), both reliable (keep last 5000; best-effort
sensor-data subscribers match them too). Its own status
(schedules accepted, late, rejected; simulated time; pause; the real-time
factor achieved) goes to /diagnostics, every DIAGNOSTICS_PERIOD_S and at once
on each schedule; it is WARN, with the problem as its message, for
5 s (PROBLEM_HOLD_NS) after a schedule was rejected or started late, so a monitor
sampling it sees the problem. /capsubot/supply_state belongs to the driver.

Time: with publish_clock false the simulation runs on the wall clock (ROS
system time). With publish_clock true it runs in simulated time from 0,
publishes /clock and runs at real_time_factor (0 = as fast as possible, in
chunks of chunk_duration with callbacks served between chunks); schedule
start times are then simulated time. Services ~/pause (SetBool), ~/step
(StepSimulation, while paused) and ~/reset (Trigger).

Several robots in simulated time share one clock: one sim_node (the clock
owner) has publish_clock true; the others have publish_clock false and
use_sim_time true and *follow* /clock: each starts at the first /clock it
receives and advances its own robot up to the latest /clock, never beyond
(real_time_factor, pause, step and end_time are the owner's).

Threads: the executor spins in its own thread and its callbacks post their
work to the simulation thread (run()), which owns the simulator, so work is
done between chunks and never costs a poll of the executor. In real time
each sample is computed just ahead of its instant and published at it.
State and tracking go out pre-serialized (HeaderedEncoder), one slice of a
numpy buffer per message.

All physics and timing logic is in capsubot_sim.simulator; this node
declares parameters and wires topics and services.
"""
from __future__ import annotations

import concurrent.futures
import math
import queue
import signal
import sys
import threading
import time
from typing import Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from capsubot_msgs.msg import CapsuleState as CapsuleStateMsg
from capsubot_msgs.msg import Tracking, VoltageSchedule
from capsubot_msgs.srv import StepSimulation
from capsubot_common import names
from capsubot_common.node_args import check_node_parameters, exit_if_help
from capsubot_common.signals import STOP_SIGNALS, StopFlag, ignore_stop_signals, limited_teardown
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import SetBool, Trigger

from capsubot_sim.model import CapsuleState, ModelParams, load_model_file
from capsubot_sim.model.params import DESCRIPTIONS
from capsubot_sim.simulator import (NS_PER_S, AdvanceResult, Pacer, ScheduleRequest, Simulator,
                                    SupplySettings, TrackingSettings, seconds_to_ns)

NODE_NAME = 'sim_node'
STATE_TOPIC = names.STATE  # relative: they follow the node's namespace
TRACKING_TOPIC = names.TRACKING
SCHEDULE_TOPIC = names.SCHEDULE
DIAGNOSTICS_PERIOD_S = 1.0
PROBLEM_HOLD_NS = 5 * NS_PER_S  # wall time the status stays WARN after a rejection or late start
# Real time: each sample is computed up to REAL_TIME_LEAD_NS before its
# instant and then published at the instant, sleeping but for the last
# BUSY_WAIT_NS (a sleep overshoots by ~0.1 ms, more on a loaded machine).
REAL_TIME_LEAD_NS = 500_000
BUSY_WAIT_NS = 200_000
DIAGNOSTIC_NAME = 'capsubot_sim: simulator'

# State and tracking: reliable, so that a reliable subscriber (the recorder) gets what the
# transport loses under CPU load re-sent (measured: best-effort readers beside the suite lost
# 20-70 ms windows of both topics at a load of 5-11 on 2 cores; a reliable one none, and the
# simulator's CPU did not change measurably; bench/bench_recorder.py). Best-effort
# subscribers (sensor-data QoS, the controller) match it and get best-effort delivery.
# Keep last 5000: 5 s of state to re-send from, longer than the 3 s between a Fast DDS
# writer's heartbeats, after which a reader asks for what it missed (with 1000, a 0.67 s
# window was lost for good at a load of 10.6); a keep-last writer never blocks on a reader.
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Reliable and transient-local: a simulator started late still gets the current schedule.
SCHEDULE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
# As Gazebo and rosbag2 publish /clock (and rclpy's time source subscribes).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Encapsulation header of a CDR little-endian (XCDR1) serialized message.
CDR_LITTLE_ENDIAN = b'\x00\x01\x00\x00'
# Fields after the header, in message order (CapsuleState.msg, Tracking.msg).
STATE_FIELDS = (('x', '<f8'), ('x_dot', '<f8'), ('xi', '<f8'), ('xi_dot', '<f8'), ('force', '<f8'),
                ('friction', '<f8'), ('voltage', '<f8'), ('stuck', '?'))
TRACKING_FIELDS = (('housing', '<f8'), ('core', '<f8'))

# Ranges of the model.* parameters (the model's own validation applies on top).
MODEL_RANGES = {
    'M': (1e-4, 100.0), 'm': (1e-4, 100.0), 'c': (1e-3, 1e6), 'F0': (0.0, 1000.0), 'mu': (0.0, 10.0),
    'g': (0.01, 100.0), 'nominal_voltage': (0.01, 1000.0), 'coil_time_constant': (0.0, 10.0),
    'force_exponent': (0.1, 10.0), 'force_gradient': (-1e4, 1e4),
    'stop_backward': (0.0, 1.0), 'stop_forward': (0.0, 1.0), 'restitution': (0.0, 1.0), 'air_gap': (0.0, 1.0),
    'inductance_gap_share': (0.0, 1.0),
}
MODEL_PREFIX = 'model.'

# name -> (default, description, (from, to) or None, read_only); the model.* parameters are
# declared after model_file is read (their defaults come from it), see SimNode._declare_model.
PARAMETERS = {
    'model_file': ('', 'Model file (YAML with a model: mapping, SI units; capsubot identify --out writes '
                   'one): the defaults of the model.* parameters; empty: Table 1 and the ideal solenoid. '
                   'A model.* parameter given explicitly overrides the file.', None, True),
    'max_voltage': (20.0, 'Highest voltage the simulated supply outputs (V); schedules above it '
                    'are rejected. Applies to schedules received afterwards.', (0.01, 1000.0), False),
    'voltage_tolerance': (0.001, 'Programming resolution (V): samples within it below 0 V or above '
                          'max_voltage are output as 0 V or max_voltage, further out rejected.',
                          (0.0, 1.0), False),
    'step': (0.001, 'Duration of one supply list sample (s); schedules must use it (within 1 ns).',
             (1e-6, 10.0), True),
    'state_rate': (1000.0, 'Rate of /capsubot/state in simulated time (Hz).', (1.0, 100000.0), True),
    'tracking_rate': (240.0, 'Camera rate of /capsubot/tracking in simulated time (Hz).',
                      (1.0, 100000.0), True),
    'tracking_noise': (0.0, 'Standard deviation of the Gaussian noise on each marker position (m).',
                       (0.0, 1.0), False),
    'seed': (0, 'Seed of the tracking noise generator (numpy.random.Generator).', (0, 2**31 - 1), True),
    'housing_marker_offset': (0.0, 'Housing marker position minus x (m).', (-100.0, 100.0), False),
    'core_marker_offset': (0.0, 'Core marker position minus (x + xi) (m).', (-100.0, 100.0), False),
    'publish_clock': (False, 'False: run on the wall clock. True: simulated time from 0, published '
                      'on /clock, paced by real_time_factor.', None, True),
    'real_time_factor': (1.0, 'Simulated seconds per wall second with publish_clock (1.0 = real '
                         'time, 0 = as fast as possible).', (0.0, 1000.0), False),
    'chunk_duration': (0.005, 'Longest simulated time advanced between callbacks (s); as fast as '
                       'possible runs advance exactly this much at a time.', (1e-4, 1.0), True),
    'end_time': (0.0, 'With publish_clock: pause when simulated time reaches it (s); 0 = never.',
                 (0.0, 1e7), False),
    'start_paused': (False, 'With publish_clock: start paused (resume with ~/pause false), so '
                     'schedules can be queued first.', None, True),
    'x0': (0.0, 'Initial housing position (m); also where ~/reset puts it.', (-100.0, 100.0), False),
    'x_dot0': (0.0, 'Initial housing velocity (m/s).', (-10.0, 10.0), False),
    'xi0': (0.0, 'Initial core offset from the unstrained spring (m).', (-1.0, 1.0), False),
    'xi_dot0': (0.0, 'Initial core rate (m/s).', (-10.0, 10.0), False),
    'frame_id': ('rail', 'frame_id of the state and tracking headers (the rail, inertial).', None, True),
}
MODEL_FIELDS = tuple(MODEL_RANGES)
SUPPLY_FIELDS = ('step', 'max_voltage', 'voltage_tolerance')
INITIAL_FIELDS = ('x0', 'x_dot0', 'xi0', 'xi_dot0')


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


def _descriptor(name: str, default, description: str, bounds, read_only: bool) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if bounds is not None and isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                              to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None and isinstance(default, int) and not isinstance(default, bool):
        descriptor.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=1)]
    return descriptor


def _model_params(values) -> ModelParams:
    return ModelParams(**{name: values[MODEL_PREFIX + name] for name in MODEL_FIELDS})


def _supply(values) -> SupplySettings:
    return SupplySettings(**{name: values[name] for name in SUPPLY_FIELDS})


def _tracking(values) -> TrackingSettings:
    return TrackingSettings(housing_marker_offset=values['housing_marker_offset'],
                            core_marker_offset=values['core_marker_offset'],
                            noise=values['tracking_noise'])


def _initial_state(values) -> CapsuleState:
    x_dot = values['x_dot0']
    return CapsuleState(x=values['x0'], x_dot=x_dot, xi=values['xi0'], xi_dot=values['xi_dot0'],
                        slip=int(np.sign(x_dot)))


def _time_msg(t_ns: int) -> Time:
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


class SimNode(Node):
    """Parameters, topics and services around a Simulator and a Pacer."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        # Set by SIGINT/SIGTERM/SIGHUP: the simulation thread finishes its step and
        # returns before the context is shut down (no publish on a dying context).
        self.stop_requested = StopFlag()
        for name, (default, description, bounds, read_only) in PARAMETERS.items():
            self.declare_parameter(name, default, _descriptor(name, default, description, bounds, read_only))
        self._declare_model(self.get_parameter('model_file').value)
        check_node_parameters(self)  # a misspelt parameter or a file without our section
        values = {name: self.get_parameter(name).value for name in PARAMETERS}
        values.update({MODEL_PREFIX + name: self.get_parameter(MODEL_PREFIX + name).value
                       for name in MODEL_FIELDS})
        self._values = values
        self.publish_clock = bool(values['publish_clock'])
        # use_sim_time without a clock of our own: another sim_node's /clock is the time.
        self.follow_clock = bool(self.get_parameter('use_sim_time').value) and not self.publish_clock
        simulated = self.publish_clock or self.follow_clock
        self._simulator = Simulator(
            _model_params(values), _initial_state(values), supply=_supply(values),
            tracking=_tracking(values), state_rate=values['state_rate'],
            tracking_rate=values['tracking_rate'], seed=values['seed'],
            start_ns=0 if simulated else time.time_ns())
        problem = _wall_clock_conflict(values, self.follow_clock) if not self.publish_clock else ''
        if problem:
            raise ValueError(problem)
        self._pacer = Pacer(real_time=not simulated, follow=self.follow_clock,
                            real_time_factor=values['real_time_factor'] if self.publish_clock else 1.0,
                            chunk_ns=seconds_to_ns(values['chunk_duration']),
                            end_ns=self._end_ns(values['end_time']),
                            paused=self.publish_clock and bool(values['start_paused']),
                            lead_ns=REAL_TIME_LEAD_NS)
        self._frame_id = values['frame_id']
        self._state_encoder = HeaderedEncoder(self._frame_id, STATE_FIELDS)
        self._tracking_encoder = HeaderedEncoder(self._frame_id, TRACKING_FIELDS)
        self._counts = {'accepted': 0, 'late': 0, 'rejected': 0}
        self._last_rejection = ''
        self._last_late = ''
        self._problem = ''  # the latest rejection or late start, WARN until _problem_until_ns
        self._problem_until_ns = 0  # time.monotonic_ns()
        self._end_reported = False
        self._rate_mark = (time.monotonic_ns(), self._simulator.time_ns)
        self._achieved_factor = math.nan
        self._lateness: list[np.ndarray] = []

        self._state_pub = self.create_publisher(CapsuleStateMsg, STATE_TOPIC, SAMPLE_QOS)
        self._tracking_pub = self.create_publisher(Tracking, TRACKING_TOPIC, SAMPLE_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, names.CLOCK, CLOCK_QOS) if self.publish_clock else None
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        # Callbacks run in the executor's thread and hand their work to the
        # simulation thread (run()), which owns the simulator.
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.create_subscription(VoltageSchedule, SCHEDULE_TOPIC,
                                 lambda msg: self._post(self._on_schedule, msg), SCHEDULE_QOS)
        self._before_clock: list[VoltageSchedule] = []  # a follower's schedules before its first /clock
        if self.follow_clock:
            self.create_subscription(ClockMsg, names.CLOCK,
                                     lambda msg: self._post(self._on_clock, msg), CLOCK_QOS)
        self.create_service(Trigger, '~/reset', self._served(self._on_reset))
        self.create_service(SetBool, '~/pause', self._served(self._on_pause))
        self.create_service(StepSimulation, '~/step', self._served(self._on_step))
        self.create_timer(DIAGNOSTICS_PERIOD_S, lambda: self._post(self._publish_diagnostics),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        mode = (f'simulated time, real_time_factor {self._pacer.real_time_factor:g}'
                if self.publish_clock else 'simulated time following /clock (another sim_node '
                'owns it)' if self.follow_clock else 'real time (wall clock)')
        self.get_logger().info(
            f'simulating {mode}; state {self._simulator.state_rate:g} Hz, tracking '
            f'{self._simulator.tracking_rate:g} Hz; {"paused" if self._pacer.paused else "running"}')
        if self._clock_pub is not None:
            self._publish_clock()

    def _declare_model(self, model_file: str) -> None:
        """Declare model.* with the model file's values (or the defaults) as their defaults.

        Raises ValueError (the node does not start) when the file is not a valid model file.
        """
        base = load_model_file(model_file) if model_file else ModelParams()
        for name in MODEL_FIELDS:
            default = getattr(base, name)
            description = (f'{DESCRIPTIONS[name]}. Runtime: an environment change, applied from the next '
                           'integration step.')
            self.declare_parameter(MODEL_PREFIX + name, default,
                                   _descriptor(MODEL_PREFIX + name, default, description, MODEL_RANGES[name],
                                               False))
        if model_file:
            overridden = [f'{MODEL_PREFIX}{name} = {self.get_parameter(MODEL_PREFIX + name).value!r} '
                          f'(file: {getattr(base, name)!r})' for name in MODEL_FIELDS
                          if self.get_parameter(MODEL_PREFIX + name).value != getattr(base, name)]
            self.get_logger().info(f'model from {model_file}' + (
                '; given explicitly, overriding the file: ' + ', '.join(overridden) if overridden else ''))

    @staticmethod
    def _end_ns(end_time: float) -> int | None:
        return seconds_to_ns(end_time) if end_time > 0.0 else None

    # --- main loop -------------------------------------------------------
    def _wall_ns(self) -> int:
        return time.time_ns() if self._pacer.real_time else time.monotonic_ns()

    def run(self) -> None:
        """The simulation thread: advance, publish and do the posted work until shutdown.

        The executor spins in another thread (see main()) and blocks in its
        wait while nothing arrives, so serving callbacks costs nothing between
        them; waits for the next sample are waits on the inbox.
        """
        wait_s = 0.0
        try:
            while self.context.ok() and not self.stop_requested.is_set():
                self._serve(wait_s)
                self._tick()
                # The executor thread gets the GIL within the switch interval
                # (5 ms) when a callback arrives; no explicit yield (sleep(0)
                # costs more than a chunk on a loaded machine).
                wait_s = self._pacer.wait_s(self._wall_ns(), self._simulator.time_ns,
                                            self._simulator.next_sample_ns)
        except Exception:
            if self.context.ok():
                raise  # a shutdown (signal) between the check and a publish is no error
        finally:
            self._fail_posted(RuntimeError('simulator shutting down'))

    def _post(self, work, *args) -> concurrent.futures.Future:
        """Queue work for the simulation thread; its result comes in the future."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._inbox.put((work, args, future))
        return future

    def _served(self, handler):
        """A service callback that has the simulation thread run handler(request, response)."""
        def callback(request, response):
            try:
                return self._post(handler, request, response).result()
            except RuntimeError as error:
                response.success = False
                response.message = str(error)
                return response
        return callback

    def _serve(self, wait_s: float) -> None:
        """Do the posted work, waiting up to wait_s for the first item."""
        try:
            item = self._inbox.get(timeout=wait_s) if wait_s > 0.0 else self._inbox.get_nowait()
            while True:
                work, args, future = item
                if future.set_running_or_notify_cancel():
                    try:
                        future.set_result(work(*args))
                    except Exception as error:  # reported to the caller, the loop goes on
                        future.set_exception(error)
                        self.get_logger().error(f'{work.__name__} failed: {error!r}')
                item = self._inbox.get_nowait()
        except queue.Empty:
            pass

    def _fail_posted(self, error: Exception) -> None:
        while True:
            try:
                _, _, future = self._inbox.get_nowait()
            except queue.Empty:
                return
            if future.set_running_or_notify_cancel():
                future.set_exception(error)

    def _tick(self) -> None:
        """Advance as far as the pacer allows, once a sample or a chunk end is due."""
        sim = self._simulator
        sim_ns = sim.time_ns
        target = self._pacer.target(self._wall_ns(), sim_ns, sim.next_sample_ns)
        if target > sim_ns and (target >= sim.next_sample_ns or target % self._pacer.chunk_ns == 0
                                or self._pacer.at_end(target)):
            self._advance_to(target)
            if self._pacer.at_end(target) and not self._end_reported:
                self._end_reported = True
                self._pacer.pause()
                self.get_logger().info(f'end_time reached at {target / NS_PER_S:.6f} s; paused')
                self._publish_diagnostics()
        elif self._clock_pub is not None and self._pacer.paused:
            self._publish_clock()  # keeps late joiners on simulated time while paused

    def _advance_to(self, target_ns: int) -> None:
        result = self._simulator.advance(target_ns)
        if self._pacer.real_time:  # computed ahead, published at the instant
            hold_ns = target_ns - time.time_ns()
            if hold_ns > BUSY_WAIT_NS:
                time.sleep((hold_ns - BUSY_WAIT_NS) / NS_PER_S)
            while time.time_ns() < target_ns:  # the last stretch: sleep would overshoot it
                pass
        self._publish(result)
        if self._clock_pub is not None:
            self._publish_clock()
        elif self._pacer.real_time and len(result.states):  # how late the states went out (ns)
            self._lateness.append(time.time_ns() - result.states.time_ns)

    def _publish_clock(self) -> None:
        self._clock_pub.publish(ClockMsg(clock=_time_msg(self._simulator.time_ns)))

    def _publish(self, result: AdvanceResult) -> None:
        for sequence in result.activated:
            self.get_logger().debug(f'schedule {sequence} started')
        for publisher, encoder, samples in ((self._state_pub, self._state_encoder, result.states),
                                            (self._tracking_pub, self._tracking_encoder, result.tracking)):
            if len(samples) and publisher.get_subscription_count():
                publish = publisher.publish
                for message in encoder.encode(samples):
                    publish(message)

    # --- inputs ----------------------------------------------------------
    def _on_clock(self, msg: ClockMsg) -> None:
        """Follow the clock owner: start where its clock is, then advance up to it."""
        clock_ns = msg.clock.sec * NS_PER_S + msg.clock.nanosec
        first = self._pacer.followed_ns is None
        self._pacer.follow_to(clock_ns)
        if first:
            self._simulator.join_clock(clock_ns)
            self.get_logger().info(f'following /clock from {clock_ns / NS_PER_S:.6f} s')
            early, self._before_clock = self._before_clock, []
            for msg in early:  # held until the simulation stood at the owner's time
                self._on_schedule(msg)

    def _on_schedule(self, msg: VoltageSchedule) -> None:
        if self.follow_clock and self._pacer.followed_ns is None:
            self._before_clock.append(msg)
            return
        request = ScheduleRequest(start_ns=msg.start_time.sec * NS_PER_S + msg.start_time.nanosec,
                                  step=msg.step, voltages=np.asarray(msg.voltages, dtype=float),
                                  output_enabled=msg.output_enabled, sequence=msg.sequence)
        result = self._simulator.submit(request)
        log = self.get_logger()
        if not result.accepted:
            self._counts['rejected'] += 1
            self._last_rejection = f'schedule {result.sequence} rejected: {result.reason}'
            self._hold_problem(self._last_rejection)
            log.warning(self._last_rejection)
        else:
            self._counts['accepted'] += 1
            if result.late and msg.output_enabled:
                # A PWM change planned for an instant that had passed when it
                # arrived; a stop is always "late" (immediate by design).
                self._counts['late'] += 1
                self._last_late = f'schedule {result.sequence} late: {result.reason}'
                self._hold_problem(self._last_late)
                log.info(self._last_late)
            else:
                log.debug(f'schedule {result.sequence} accepted: starts at '
                         f'{result.start_ns / NS_PER_S:.9f} s, period {len(msg.voltages) * msg.step:g} s, '
                         f'output {"on" if msg.output_enabled else "off"}')
        self._publish_diagnostics()

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        changed = {p.name for p in parameters}
        try:
            params = _model_params(values)
            supply = _supply(values)
            tracking = _tracking(values)
            initial = _initial_state(values)
            if not self.publish_clock and changed & SIMULATED_TIME_ONLY:
                raise ValueError(_wall_clock_conflict(values) or
                                 f'{", ".join(sorted(changed & SIMULATED_TIME_ONLY))} apply only '
                                 'with publish_clock true (simulated time)')
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._values = values
        self._post(self._apply_parameters, values, changed, params, supply, tracking, initial)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in parameters))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, values, changed, params, supply, tracking, initial) -> None:
        """In the simulation thread: the validated values take effect from the next advance."""
        if 'real_time_factor' in changed:
            self._pacer.set_real_time_factor(values['real_time_factor'])
        self._simulator.set_params(params)
        self._simulator.set_supply(supply)
        self._simulator.set_tracking(tracking)
        self._simulator.set_initial_state(initial)
        if 'end_time' in changed:
            self._pacer.end_ns = self._end_ns(values['end_time'])
            self._end_reported = self._pacer.at_end(self._simulator.time_ns)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._simulator.reset()
        state = self._simulator.state
        response.success = True
        response.message = (f'robot reset to x={state.x:g} m, xi={state.xi:g} m at '
                            f'{self._simulator.time_ns / NS_PER_S:.6f} s; schedules and time run on')
        self.get_logger().info(response.message)
        return response

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        if not self.publish_clock:
            response.success = False
            response.message = ("this simulator follows another's /clock: pause the clock owner"
                                if self.follow_clock else
                                'pause needs simulated time (publish_clock true)')
        elif request.data:
            self._pacer.pause()
            response.success = True
            response.message = f'paused at {self._simulator.time_ns / NS_PER_S:.6f} s'
        elif self._pacer.at_end(self._simulator.time_ns):
            response.success = False
            response.message = 'end_time reached; raise end_time (or set it to 0) to run on'
        else:
            self._pacer.resume()
            response.success = True
            response.message = f'running from {self._simulator.time_ns / NS_PER_S:.6f} s'
        self.get_logger().info(response.message)
        self._publish_diagnostics()
        return response

    def _on_step(self, request: StepSimulation.Request,
                 response: StepSimulation.Response) -> StepSimulation.Response:
        if not (self.publish_clock and self._pacer.paused):
            response.success = False
            response.message = 'step needs a paused simulation in simulated time (publish_clock true)'
        elif request.periods < 1:
            response.success = False
            response.message = f'periods must be >= 1, got {request.periods}'
        else:
            target = self._simulator.boundary_after(request.periods)
            chunk = self._pacer.chunk_ns
            while self._simulator.time_ns < target:
                self._advance_to(min(target, (self._simulator.time_ns // chunk + 1) * chunk))
            response.success = True
            response.message = f'stepped {request.periods} period(s) to {target / NS_PER_S:.6f} s'
        response.sim_time = _time_msg(self._simulator.time_ns)
        return response

    # --- status ----------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        sim = self._simulator
        wall_now, sim_now = time.monotonic_ns(), sim.time_ns
        wall_mark, sim_mark = self._rate_mark
        if wall_now - wall_mark >= NS_PER_S // 2:
            self._achieved_factor = (sim_now - sim_mark) / (wall_now - wall_mark)
            self._rate_mark = (wall_now, sim_now)
        if self._problem and time.monotonic_ns() < self._problem_until_ns:
            level, message = DiagnosticStatus.WARN, self._problem
        else:
            level = DiagnosticStatus.OK
            message = 'paused' if self._pacer.paused or self._pacer.at_end(sim_now) else 'running'
        state = sim.state
        lateness = np.concatenate(self._lateness) if self._lateness else np.zeros(0)
        self._lateness = []
        values = {
            'mode': ('simulated' if self.publish_clock else 'following_clock' if self.follow_clock
                     else 'real_time'),
            'sim_time': f'{sim_now / NS_PER_S:.9f}',
            'paused': str(self._pacer.paused),
            'end_reached': str(self._pacer.at_end(sim_now)),
            'real_time_factor': f'{self._pacer.real_time_factor:g}',
            'real_time_factor_achieved': f'{self._achieved_factor:.3f}',
            'active_sequence': str(sim.active_sequence if sim.active_sequence is not None else ''),
            'pending': ' '.join(f'{seq}@{start / NS_PER_S:.9f}' for seq, start in sim.pending),
            'output_enabled': str(sim.output_enabled),
            'period': '' if sim.running_period_ns is None else f'{sim.running_period_ns / NS_PER_S:.9f}',
            'accepted': str(self._counts['accepted']),
            'late': str(self._counts['late']),
            'rejected': str(self._counts['rejected']),
            'last_rejection': self._last_rejection,
            'last_late': self._last_late,
            'state_lateness_p50_ms': f'{np.percentile(lateness, 50) / 1e6:.4f}' if lateness.size else '',
            'state_lateness_p99_ms': f'{np.percentile(lateness, 99) / 1e6:.4f}' if lateness.size else '',
            'state_lateness_max_ms': f'{lateness.max() / 1e6:.4f}' if lateness.size else '',
            'x': f'{state.x:.9g}',
            'x_dot': f'{state.x_dot:.9g}',
        }
        status = DiagnosticStatus(level=level, name=DIAGNOSTIC_NAME, message=message,
                                  hardware_id=self.get_fully_qualified_name(),  # whose, on the global topic
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = _time_msg(sim_now)
        self._diagnostics_pub.publish(array)

    def _hold_problem(self, message: str) -> None:
        self._problem = message
        self._problem_until_ns = time.monotonic_ns() + PROBLEM_HOLD_NS


SIMULATED_TIME_ONLY = {'real_time_factor', 'end_time', 'start_paused'}


def _wall_clock_conflict(values: dict, following: bool = False) -> str:
    """Why these parameters cannot run without a clock of our own (publish_clock false: the
    wall clock, or `following` another's /clock), or ''."""
    ignored = [name for name, idle in (('real_time_factor', 1.0), ('end_time', 0.0),
                                       ('start_paused', False)) if values[name] != idle]
    if not ignored:
        return ''
    if following:
        return (f'{", ".join(ignored)} belong to the clock owner (the sim_node with publish_clock '
                'true); a simulator following /clock (use_sim_time true, publish_clock false) has '
                'none of its own')
    return (f'{", ".join(ignored)} apply only with publish_clock true (simulated time); on the '
            'wall clock leave real_time_factor 1.0, end_time 0.0 and start_paused false')


def _spin(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP; then stop the simulation thread, the
    executor thread, and only then destroy the node and shut rclpy down."""
    exit_if_help(sys.argv if args is None else [NODE_NAME, *args], NODE_NAME, __doc__,
                 ((name, spec[0], spec[1]) for name, spec in PARAMETERS.items()))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = SingleThreadedExecutor()
    spinner = threading.Thread(target=_spin, args=(executor,), name='ros_callbacks', daemon=True)
    stop_early = StopFlag()

    def request_stop(signum, frame):
        stop_early.set()
        if node is not None:
            node.stop_requested.set()

    for signum in STOP_SIGNALS:
        signal.signal(signum, request_stop)
    try:
        node = SimNode()
        if stop_early.is_set():
            return 0
        executor.add_node(node)
        spinner.start()
        node.run()
    except ExternalShutdownException:
        pass
    except (ValueError, InvalidParameterValueException) as error:
        print(f'{NODE_NAME}: {error}', file=sys.stderr)
        return 1
    finally:
        with limited_teardown():
            executor.shutdown(timeout_sec=1.0)
            if spinner.is_alive():
                spinner.join(timeout=1.0)
            if node is not None and not spinner.is_alive():
                node.destroy_node()
            rclpy.try_shutdown()
        ignore_stop_signals()  # a repeated Ctrl-C while the interpreter exits changes nothing
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
