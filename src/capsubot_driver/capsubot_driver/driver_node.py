"""`driver_node`: the managed node between PWM commands and the programmable supply.

Safety model (README "Safety"): the output is on only while the node is
*active* and supervised: commands keep arriving (command_timeout), the link
to the output device is healthy and the device does what it was told. Any
loss of supervision turns the output off at once and *latches* it off: the
node deactivates itself (lifecycle `inactive`, supply_state `fault` with the
reason in `stop_reason`), so commands are refused until someone activates it
again (`ros2 lifecycle set /driver_node activate`, or `capsubot up` anew).
Losses that latch: the command watchdog (the commander went silent while
the output was on), a link fault, the supply changing its output by itself
(its protection or watchdog), a clock jump, and instrument errors (a refused
command) MAX_CONSECUTIVE_ERRORS times in a row; a single instrument error
turns the output off and the next command may try again.

Configuration is checked at configure, which fails with the reason: limits
against the instrument's rating, the resource string and the VISA backend
it needs, timings against the instrument's watchdog (mandatory with scpi:
instrument_watchdog_delay 0 needs unsafe_disable_instrument_watchdog), and
the first connection. At run time limits only tighten and the watchdogs
only shorten; everything else is read-only.

Topics: subscribes /capsubot/pwm (PwmCommand); publishes /capsubot/schedule
(VoltageSchedule) and /capsubot/supply_state (SupplyState), both reliable
and transient-local depth 1, and /diagnostics. With the sim backend it also
reads the simulator's /diagnostics (a rejected schedule is a fault). The
decisions live in core.DriverCore, the instrument in backends.py; this
module wires parameters, topics, timers and the lifecycle.
"""
from __future__ import annotations

import math
import signal
import sys
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from builtin_interfaces.msg import Time
from capsubot_common import names
from capsubot_common.node_args import check_node_parameters, exit_if_help
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.signals import STOP_SIGNALS, StopFlag, ignore_stop_signals, limited_teardown
from capsubot_msgs.msg import PwmCommand, SupplyState, VoltageSchedule
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.msg import Transition
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from .backends import BackendStatus, OutputBackend, ScpiBackend, SimBackend
from .core import CommandRejected, DriverCore, Limits, ScheduleEvent, watchdog_timing_problem
from .scpi.profiles import InstrumentError, SupplySetup, make_profile, profile_names
from .scpi.transport import (ConnectionFault, VisaSettings, VisaTransport, check_resource,
                             decode_escapes)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
COMMANDS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
WATCHDOG_PERIOD = 0.02     # s of ROS time between watchdog checks
STATUS_POLL_PERIOD = 0.02  # s (steady clock) between backend status polls
DIAGNOSTICS_PERIOD = 1.0   # s (steady clock)
MAX_CONSECUTIVE_ERRORS = 3  # instrument errors in a row before the output is latched off
MAX_SUPPLY_COMMAND_TIMEOUT = 1.0  # s: the command watchdog with a real supply (wall clock)
SIMULATOR_DIAGNOSTIC_NAME = 'capsubot_sim: simulator'  # what sim_node names its status

# name: (default, description, range (low, high) or None, read_only)
PARAMETERS = {
    'backend': ('sim', "output backend: 'sim' (the simulator executes /capsubot/schedule) or "
                "'scpi' (a programmable supply over PyVISA)", None, True),
    'resource': ('TCPIP::127.0.0.1::5025::SOCKET', 'VISA resource string of the supply '
                 '(TCPIP SOCKET/INSTR, ASRL, USB); scpi backend', None, True),
    'profile': ('keysight_n6700', 'instrument profile, one of: ' + ', '.join(profile_names()),
                None, True),
    'channel': (1, 'output channel of the supply (SCPI channel list (@n))', (1, 4), True),
    'shared_instrument': (False, 'other drivers drive other channels of the same instrument (one '
                          'VISA session each): lists run a finite LIST:COUN re-armed by this '
                          'driver, so its channel returns to 0 V within instrument_watchdog_delay '
                          'if it dies (the I/O watchdog is global: the other drivers feed it), '
                          'and the watchdog is never disarmed on close', None, True),
    'step': (0.001, 's, time step of the supply schedule grid (paper sect. 6.1: 1 ms)',
             (1e-6, 1.0), True),
    'max_voltage': (20.0, 'V, highest amplitude accepted; checked against the instrument '
                    'rating; can only be lowered at run time', (0.001, 1000.0), False),
    'max_current': (2.0, 'A, current limit programmed into the supply (CURR); can only be '
                    'lowered at run time', (0.001, 1000.0), False),
    'ovp_margin': (0.5, 'V, the supply\'s over-voltage protection (VOLT:PROT) is set to '
                   'max_voltage + ovp_margin', (0.0, 100.0), True),
    'min_period': (0.01, 's, shortest PWM period accepted; can only be raised at run time',
                   (1e-6, 1000.0), False),
    'max_period': (1.0, 's, longest PWM period accepted; can only be lowered at run time',
                   (1e-6, 1000.0), False),
    'command_timeout': (0.5, 's (ROS time) without an accepted command before the output is '
                        'latched off (the commander went silent); at most 1 s with the scpi '
                        'backend; can only be shortened at run time', (0.02, 10.0), False),
    'schedule_lead_time': (0.03, 's, earliest start of a new schedule after the command '
                           '(time for the schedule to reach its executor: DDS, the SCPI upload)',
                           (0.0, 1.0), False),
    'readback_rate': (5.0, 'Hz, measured voltage/current read-back (keeps the instrument '
                      'watchdog fed) and periodic supply_state', (0.1, 100.0), True),
    'instrument_watchdog_delay': (1.0, 's, the supply turns its output off by itself after '
                                  'this long without SCPI I/O (driver, host or link dead); '
                                  'whole seconds on the N6700; 0 only with '
                                  'unsafe_disable_instrument_watchdog', (0.0, 3600.0), True),
    'unsafe_disable_instrument_watchdog': (False, 'allow instrument_watchdog_delay 0: the '
                                           'output then stays on if the driver dies (logged '
                                           'at every configure)', None, True),
    'reconnect_initial_backoff': (0.2, 's, first wait before reconnecting after a fault '
                                  '(doubles per failure)', (0.01, 60.0), True),
    'reconnect_max_backoff': (5.0, 's, longest wait between reconnection attempts',
                              (0.01, 600.0), True),
    'visa_timeout': (0.5, 's, I/O timeout of each SCPI read/write; with 1/readback_rate it '
                     'must stay below instrument_watchdog_delay', (0.01, 60.0), True),
    'visa_open_timeout': (1.0, 's, timeout to open the VISA session', (0.01, 60.0), True),
    'read_termination': ('\\n', 'reply termination (escapes such as \\n, \\r\\n allowed)', None,
                         True),
    'write_termination': ('\\n', 'command termination (escapes allowed)', None, True),
    'query_delay': (0.0, 's between writing a query and reading its reply', (0.0, 10.0), True),
    'autostart': (False, 'configure and activate on start (no lifecycle supervisor needed)',
                  None, True),
}
LIMIT_NAMES = ('max_voltage', 'min_period', 'max_period')

# Valid transitions per primary state: id -> label (lifecycle_msgs/Transition).
TRANSITIONS = {
    'unconfigured': {Transition.TRANSITION_CONFIGURE: 'configure',
                     Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: 'shutdown'},
    'inactive': {Transition.TRANSITION_CLEANUP: 'cleanup',
                 Transition.TRANSITION_ACTIVATE: 'activate',
                 Transition.TRANSITION_INACTIVE_SHUTDOWN: 'shutdown'},
    'active': {Transition.TRANSITION_DEACTIVATE: 'deactivate',
               Transition.TRANSITION_ACTIVE_SHUTDOWN: 'shutdown'},
    'finalized': {},
}


def _descriptor(name: str) -> ParameterDescriptor:
    default, description, value_range, read_only = PARAMETERS[name]
    descriptor = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if value_range is not None and isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(value_range[0]), to_value=float(value_range[1]), step=0.0)]
    elif value_range is not None and isinstance(default, int) and not isinstance(default, bool):
        descriptor.integer_range = [IntegerRange(
            from_value=value_range[0], to_value=value_range[1], step=1)]
    return descriptor


def _stamp(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class DriverNode(LifecycleNode):
    """Lifecycle node wiring DriverCore and an OutputBackend to ROS (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('driver_node', **kwargs)
        for name, spec in PARAMETERS.items():
            self.declare_parameter(name, spec[0], _descriptor(name))
        check_node_parameters(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Invalid transitions are refused with a reason instead of raising in the executor.
        self._service_change_state.callback = self._on_change_state
        self._state = 'unconfigured'
        self._core: DriverCore | None = None
        self._backend: OutputBackend | None = None
        self._next_sequence = 1
        self._last_rejection = ''
        self._last_command_stamp = Time()
        self._rejections = 0
        self._stop_reason = ''
        self._latched = ''         # why the output was latched off (cleared by activate)
        self._latch_event: ScheduleEvent | None = None
        self._configure_error = ''
        self._seen_fault_count = 0
        self._seen_late = 0
        self._last_state_key = None
        self._state_changed = False
        self._next_state_publish = 0.0
        self._state_period = 1.0 / self.get_parameter('readback_rate').value
        self._schedule_pub = self.create_publisher(VoltageSchedule, names.SCHEDULE, LATCHED)
        self._state_pub = self.create_publisher(SupplyState, names.SUPPLY_STATE, LATCHED)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.create_subscription(PwmCommand, names.PWM, self._on_pwm, COMMANDS)
        self.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(WATCHDOG_PERIOD, self._on_watchdog_timer)
        self.create_timer(STATUS_POLL_PERIOD, self._on_status_timer, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=steady)
        if self._param('backend') == 'scpi' and self._param('unsafe_disable_instrument_watchdog'):
            self.get_logger().warning('unsafe_disable_instrument_watchdog is true: with '
                                      'instrument_watchdog_delay 0 the supply keeps its output '
                                      'on if this node dies')
        self._publish_state()

    # -- helpers ---------------------------------------------------------
    def _param(self, name: str):
        return self.get_parameter(name).value

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _limits(self, overrides: dict | None = None) -> Limits:
        values = {name: self._param(name) for name in LIMIT_NAMES}
        values.update({k: v for k, v in (overrides or {}).items() if k in values})
        return Limits(**values)

    def _check_scpi_timing(self, profile) -> None:
        """The instrument watchdog is mandatory and the timings must keep it meaningful."""
        delay = self._param('instrument_watchdog_delay')
        readback_period = 1.0 / self._param('readback_rate')
        if delay == 0.0:
            if not self._param('unsafe_disable_instrument_watchdog'):
                raise ValueError('instrument_watchdog_delay 0 would leave the supply on if the '
                                 'driver dies: give a delay (e.g. 1.0 s) or set '
                                 'unsafe_disable_instrument_watchdog true')
            self.get_logger().warning('instrument watchdog NOT armed '
                                      '(unsafe_disable_instrument_watchdog): the output stays on '
                                      'if this node, its host or the link dies')
            return
        problem = profile.watchdog_problem(delay) or watchdog_timing_problem(
            delay, readback_period, self._param('visa_timeout'), self._param('query_delay'))
        if problem:
            raise ValueError(problem)

    def _build_backend(self) -> OutputBackend:
        backend = self._param('backend')
        if backend == 'sim':
            return SimBackend(names.qualify(names.SCHEDULE, self.get_namespace()))
        if backend != 'scpi':
            raise ValueError(f"backend must be 'sim' or 'scpi', got {backend!r}")
        if self._param('use_sim_time'):
            raise ValueError('the scpi backend runs in wall-clock time: use_sim_time must be false')
        if self._param('command_timeout') > MAX_SUPPLY_COMMAND_TIMEOUT:
            raise ValueError(f'command_timeout {self._param("command_timeout"):g} s: with a real '
                             f'supply at most {MAX_SUPPLY_COMMAND_TIMEOUT:g} s, so that a lost '
                             'commander turns the output off within 1 s')
        check_resource(self._param('resource'))
        if self._param('reconnect_initial_backoff') > self._param('reconnect_max_backoff'):
            raise ValueError('reconnect_initial_backoff must be <= reconnect_max_backoff')
        settings = VisaSettings(
            resource=self._param('resource'), timeout=self._param('visa_timeout'),
            open_timeout=self._param('visa_open_timeout'),
            read_termination=decode_escapes(self._param('read_termination')),
            write_termination=decode_escapes(self._param('write_termination')),
            query_delay=self._param('query_delay'))
        transport = VisaTransport(settings)
        profile = make_profile(self._param('profile'), transport, self._param('channel'))
        self._check_scpi_timing(profile)
        setup = SupplySetup(channel=self._param('channel'), max_voltage=self._param('max_voltage'),
                            max_current=self._param('max_current'),
                            watchdog_delay=self._param('instrument_watchdog_delay'),
                            ovp_margin=self._param('ovp_margin'),
                            shared_instrument=self._param('shared_instrument'))
        logger = self.get_logger()
        return ScpiBackend(transport, profile, setup, readback_period=1.0 / self._param('readback_rate'),
                           reconnect_initial=self._param('reconnect_initial_backoff'),
                           reconnect_max=self._param('reconnect_max_backoff'),
                           log=lambda message: logger.info(message),
                           warn=lambda message: logger.warning(message))

    def _emit(self, event: ScheduleEvent | None) -> None:
        """Hand `event` to the backend and publish it."""
        if event is None:
            return
        self._next_sequence = event.sequence + 1
        if self._backend is not None:
            self._backend.apply(event)
        pwm = event.pwm
        msg = VoltageSchedule()
        msg.header.stamp = _stamp(event.stamp_ns)
        msg.sequence = event.sequence
        msg.start_time = _stamp(event.start_ns)
        msg.step = float(self._core.step if self._core else self._param('step'))
        msg.output_enabled = pwm is not None
        msg.reason = event.reason
        if pwm is not None:
            msg.voltages = pwm.voltages()
            msg.requested_period = pwm.requested_period
            msg.requested_duty = pwm.requested_duty
            msg.amplitude = pwm.amplitude
            msg.period = pwm.period
            msg.duty = pwm.duty
            msg.on_steps = pwm.on_steps
        self._schedule_pub.publish(msg)
        if pwm is None:
            self.get_logger().info(f'schedule {event.sequence}: output off ({event.reason})')
        self._state_changed = True

    def _force_off(self, reason: str, stop_reason: str) -> ScheduleEvent | None:
        if self._core is None:
            return None
        event = self._core.force_off(reason, self._now_ns(), stop_reason)
        self._stop_reason = stop_reason
        self._emit(event)
        return event

    def _wait_applied(self, event: ScheduleEvent | None, timeout: float) -> bool:
        """Block (bounded) until the backend has applied `event` or lost the link."""
        if event is None or self._backend is None:
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self._backend.status()
            if status.applied_sequence >= event.sequence or not status.connected:
                return status.connected
            time.sleep(0.005)
        return False

    def _reject(self, reason: str) -> None:
        self._last_rejection = reason
        self._rejections += 1
        self.get_logger().warning(f'command rejected: {reason}', throttle_duration_sec=1.0)
        self._publish_state()  # at once: a stream of good commands clears it again

    def _latch(self, reason: str, schedule_reason: str,
               event: ScheduleEvent | None = None) -> None:
        """Loss of supervision: output off now (`event`, or a new off schedule) and, when
        active, latched off: the node deactivates itself until the next activate."""
        if self._state != 'active':
            if event is None:
                self._force_off(schedule_reason, reason)
            return
        self._latched = reason
        self.get_logger().error(f'output latched off: {reason}; the driver deactivates itself, '
                                'activate it again to re-arm')
        self._latch_event = event or self._force_off(schedule_reason, f'latched: {reason}')
        self._stop_reason = f'latched: {reason}'
        try:
            self.trigger_deactivate()
        finally:
            self._latch_event = None
        self._stop_reason = f'latched: {reason}'
        self._publish_state()

    # -- lifecycle -------------------------------------------------------
    def _on_change_state(self, request, response):
        """/driver_node/change_state: an invalid transition is refused (success false), logged."""
        state = self._state_machine.current_state[1]
        valid = TRANSITIONS.get(state, {})
        label = request.transition.label.strip().lower()
        if label:
            chosen = next((tid for tid, name in valid.items() if name == label), None)
        else:
            chosen = request.transition.id if request.transition.id in valid else None
        if chosen is None:
            asked = label or f'id {request.transition.id}'
            self.get_logger().warning(
                f'transition {asked} refused in state {state} (valid: '
                f'{", ".join(valid.values()) or "none, the node is finalized"})')
            response.success = False
            return response
        trigger = {'configure': self.trigger_configure, 'cleanup': self.trigger_cleanup,
                   'activate': self.trigger_activate, 'deactivate': self.trigger_deactivate,
                   'shutdown': self.trigger_shutdown}[valid[chosen]]
        try:
            response.success = trigger() == TransitionCallbackReturn.SUCCESS
        except Exception as error:  # rclpy's state machine refused it after all
            self.get_logger().error(f'transition {valid[chosen]} failed: {error}')
            response.success = False
        return response

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._configure_error = ''
        try:
            backend = self._build_backend()
            core = DriverCore(
                step=self._param('step'), limits=self._limits(),
                lead_time=self._param('schedule_lead_time'),
                command_timeout=self._param('command_timeout'),
                output_check=backend.check, first_sequence=self._next_sequence)
            backend.start()
        except (ValueError, ConnectionFault, InstrumentError) as error:
            return self._configure_failed(str(error))
        except Exception as error:  # rclpy's lifecycle would swallow it without a log
            return self._configure_failed(f'{type(error).__name__}: {error}')
        self._core = core
        self._backend = backend
        self._seen_fault_count = 0
        self._seen_late = 0
        self._state = 'inactive'
        self._force_off('configure', '')
        status = backend.status()
        self.get_logger().info(f'configured: backend {backend.name}, {status.identity} '
                               f'({status.resource})')
        return TransitionCallbackReturn.SUCCESS

    def _configure_failed(self, reason: str) -> TransitionCallbackReturn:
        self._configure_error = reason
        self.get_logger().error(f'configure failed: {reason}')
        self._state_changed = True
        self._publish_state()
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        status = self._backend_status()
        if status is None or not status.connected:
            reason = status.fault if status and status.fault else 'not connected'
            self.get_logger().error(f'activate refused: supply {reason}')
            return TransitionCallbackReturn.FAILURE
        self._state = 'active'
        self._stop_reason = ''
        self._latched = ''
        self._last_rejection = ''
        self._seen_fault_count = status.fault_count
        self._publish_state()
        self.get_logger().info('active: accepting PWM commands')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._state = 'inactive'
        event = self._latch_event or self._force_off('deactivate', 'deactivated')
        if not self._wait_applied(event, self._off_timeout()):
            self.get_logger().error('deactivate: could not confirm the supply output off '
                                    '(not connected); it is forced off on reconnection')
        self._publish_state()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release('cleanup', 'cleaned up')
        self._state = 'unconfigured'
        self._latched = ''
        self._publish_state()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release('shutdown', 'shut down')
        self._state = 'finalized'
        self._publish_state()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f'lifecycle error in state {state.label}: turning the output off')
        self._release('error', f'lifecycle error in {state.label}')
        self._state = 'unconfigured'
        self._publish_state()
        return TransitionCallbackReturn.SUCCESS

    def _off_timeout(self) -> float:
        return 3.0 * self._param('visa_timeout') + self._param('visa_open_timeout') + 0.5

    def _release(self, reason: str, stop_reason: str) -> None:
        """Output off, backend closed (bounded wait); keeps the sequence for the next configure.

        The backend is closed (its close turns the instrument output off) even
        if publishing the off schedule fails, e.g. on a context shut down.
        """
        try:
            self._force_off(reason, stop_reason)
        except Exception as error:
            self.get_logger().error(f'{reason}: output-off schedule not published: {error}')
        finally:
            backend, self._backend = self._backend, None
            if backend is not None and not backend.close(self._off_timeout()):
                self.get_logger().error(f'{reason}: could not confirm the supply output off')
            self._core = None

    @property
    def finalized(self) -> bool:
        return self._state == 'finalized'

    def shutdown_output(self) -> None:
        """Run the shutdown transition unless finalized (used on SIGINT/SIGTERM/SIGHUP)."""
        if self.finalized:
            return
        self.trigger_shutdown()
        wait_for_acknowledgement(self._schedule_pub, 1.0)
        wait_for_acknowledgement(self._state_pub, 0.5)

    # -- callbacks -------------------------------------------------------
    def _on_pwm(self, msg: PwmCommand) -> None:
        self._last_command_stamp = msg.header.stamp
        if self._state != 'active' or self._core is None:
            why = f'driver_node is {self._state}, not active: command ignored'
            if self._latched:
                why = (f'driver_node is {self._state}: output latched off ({self._latched}); '
                       'activate it to re-arm: command ignored')
            elif self._configure_error and self._state == 'unconfigured':
                why += f' (configure failed: {self._configure_error})'
            if msg.amplitude == 0.0:  # a stop while off needs no complaint
                self._last_rejection = ''
                self._state_changed = True
                return
            self._reject(why)
            return
        now = self._now_ns()
        if now == 0:
            self._reject('ROS clock at 0 (use_sim_time without /clock yet): command ignored')
            return
        status = self._backend.status()
        if not status.connected:
            self._reject(f'supply not connected ({status.fault or "connecting"}): command ignored')
            return
        try:
            event = self._core.command(msg.period, msg.duty, msg.amplitude, now)
        except CommandRejected as rejection:
            self._reject(str(rejection))
            return
        if self._last_rejection:
            self._last_rejection = ''
            self._publish_state()
        if event is not None:
            self._stop_reason = self._core.stop_reason
        self._state_changed = True
        self._emit(event)

    def _on_watchdog_timer(self) -> None:
        if self._core is None:
            return
        event = self._core.check_watchdog(self._now_ns())
        if event is None:
            return
        reason = self._core.stop_reason
        self._stop_reason = reason
        self._emit(event)
        self._latch(reason, event.reason, event)

    def _on_diagnostics(self, array: DiagnosticArray) -> None:
        if not isinstance(self._backend, SimBackend):
            return
        for status in array.status:
            # /diagnostics is global: only the simulator of this driver's namespace counts.
            if (status.name == SIMULATOR_DIAGNOSTIC_NAME
                    and names.namespace_of(status.hardware_id) == self.get_namespace()):
                self._backend.observe_simulator({v.key: v.value for v in status.values})

    def _on_status_timer(self) -> None:
        status = self._backend_status()
        if status is not None and status.late_schedules != self._seen_late:
            self._seen_late = status.late_schedules
            self.get_logger().warning(
                f'a schedule started late ({status.late_schedules} so far): schedule_lead_time '
                f'{self._param("schedule_lead_time"):g} s is shorter than the way to the output',
                throttle_duration_sec=5.0)
        if status is not None and status.fault_count != self._seen_fault_count:
            self._seen_fault_count = status.fault_count
            self._on_backend_fault(status)
            return
        key = (status, self._state, self._stop_reason, self._last_rejection)
        if (self._state_changed or key != self._last_state_key
                or time.monotonic() >= self._next_state_publish):
            self._publish_state(status)

    def _on_backend_fault(self, status: BackendStatus) -> None:
        fault = status.last_fault
        if status.fault_kind == 'instrument' and status.consecutive_errors < MAX_CONSECUTIVE_ERRORS:
            self.get_logger().error(f'supply refused a command ({status.consecutive_errors} of '
                                    f'{MAX_CONSECUTIVE_ERRORS} in a row before latching): {fault}')
            self._force_off('fault', f'fault: {fault}')
            self._publish_state()
            return
        if status.fault_kind == 'instrument':
            fault = f'{MAX_CONSECUTIVE_ERRORS} instrument errors in a row, the last: {fault}'
        self.get_logger().error(f'supply fault ({status.fault_kind}): {fault}')
        self._latch(fault, 'fault')

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Run-time changes: limits only tighten, the watchdog only shortens; else refused."""
        updates = {p.name: p.value for p in parameters}
        try:
            current = self._limits()
            limits = self._limits(updates)
            loosening = current.loosening(limits)
            if loosening:
                raise ValueError(f'{loosening}: limits can only be tightened at run time '
                                 '(restart driver_node with the new limit in its parameter file)')
            if 'max_current' in updates and updates['max_current'] > self._param('max_current'):
                raise ValueError(f'max_current {updates["max_current"]:g} A is above the current '
                                 f'{self._param("max_current"):g} A: limits can only be '
                                 'tightened at run time')
            if 'command_timeout' in updates:
                value = updates['command_timeout']
                if not (math.isfinite(value) and 0.0 < value <= self._param('command_timeout')):
                    raise ValueError(f'command_timeout {value!r} s: the watchdog can only be '
                                     f'shortened at run time (now {self._param("command_timeout"):g}'
                                     ' s, never 0)')
            if 'schedule_lead_time' in updates and not (
                    math.isfinite(updates['schedule_lead_time'])
                    and updates['schedule_lead_time'] >= 0.0):
                raise ValueError(f'schedule_lead_time must be >= 0 s, got '
                                 f'{updates["schedule_lead_time"]!r}')
            if 'use_sim_time' in updates and self._param('backend') == 'scpi' \
                    and updates['use_sim_time'] != self._param('use_sim_time'):
                raise ValueError('use_sim_time cannot change at run time with the scpi backend '
                                 '(the supply runs on the wall clock)')
        except ValueError as error:
            self.get_logger().warning(f'parameter change refused: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        core = self._core
        if core is not None:
            core.command_timeout = float(updates.get('command_timeout', core.command_timeout))
            core.lead_time = float(updates.get('schedule_lead_time', core.lead_time))
            if any(name in updates for name in LIMIT_NAMES):
                event = core.set_limits(limits, self._now_ns())
                if event is not None:
                    self._stop_reason = core.stop_reason
                    self._emit(event)
        if self._backend is not None and ('max_voltage' in updates or 'max_current' in updates):
            self._backend.set_limits(limits.max_voltage,
                                     float(updates.get('max_current', self._param('max_current'))))
        self._state_changed = True
        return SetParametersResult(successful=True)

    # -- state and diagnostics -------------------------------------------
    def _backend_status(self) -> BackendStatus | None:
        return self._backend.status() if self._backend is not None else None

    def _reported_state(self, status: BackendStatus | None) -> str:
        if self._state in ('inactive', 'active') and (
                self._latched or (status is not None and not status.connected)):
            return 'fault'
        return self._state

    def _publish_state(self, status: BackendStatus | None = None) -> None:
        status = status or self._backend_status()
        now = self._now_ns()
        msg = SupplyState()
        msg.header.stamp = _stamp(now)
        msg.backend = self._param('backend')
        msg.resource = (status.resource if status else
                        self._param('resource') if msg.backend == 'scpi'
                        else names.qualify(names.SCHEDULE, self.get_namespace()))
        msg.state = self._reported_state(status)
        msg.measured_voltage = math.nan
        msg.measured_current = math.nan
        if status is not None:
            msg.identity = status.identity
            msg.connected = status.connected
            msg.output_enabled = status.output_enabled
            msg.running = status.running
            msg.measured_voltage = status.measured_voltage
            msg.measured_current = status.measured_current
            msg.fault = status.fault
        if self._latched:
            msg.fault = msg.fault or self._latched
        elif self._configure_error and self._state == 'unconfigured':
            msg.fault = f'configure failed: {self._configure_error}'
        current = self._core.in_effect(now) if self._core else None
        if current is not None:
            msg.schedule_sequence = current.sequence
            if current.pwm is not None and msg.running:
                msg.voltage_setpoint = current.pwm.amplitude
                msg.period = current.pwm.period
                msg.duty = current.pwm.duty
        msg.stop_reason = self._stop_reason
        msg.last_rejection = self._last_rejection
        msg.last_command_stamp = self._last_command_stamp
        self._state_pub.publish(msg)
        self._state_changed = False
        self._last_state_key = (status, self._state, self._stop_reason, self._last_rejection)
        self._next_state_publish = time.monotonic() + self._state_period

    def _publish_diagnostics(self) -> None:
        status = self._backend_status()
        values = {
            'backend': self._param('backend'), 'state': self._reported_state(status),
            'lifecycle': self._state, 'latched': self._latched,
            'resource': status.resource if status else self._param('resource'),
            'identity': status.identity if status else '',
            'connected': str(bool(status and status.connected)),
            'output_enabled': str(bool(status and status.output_enabled)),
            'running': str(bool(status and status.running)),
            'output_known': str(bool(status is None or status.output_known)),
            'output_note': status.output_note if status else '',
            'max_voltage': f'{self._param("max_voltage"):g} V',
            'max_current': f'{self._param("max_current"):g} A',
            'min_period': f'{self._param("min_period"):g} s',
            'max_period': f'{self._param("max_period"):g} s',
            'command_timeout': f'{self._param("command_timeout"):g} s',
            'instrument_watchdog_delay': f'{self._param("instrument_watchdog_delay"):g} s',
            'limits_hit': 'current limit (CC)' if status and status.current_limited else '',
            'rejected_commands': str(self._rejections),
            'last_rejection': self._last_rejection, 'stop_reason': self._stop_reason,
            'fault': status.fault if status else self._configure_error,
            'last_fault': status.last_fault if status else '',
            'faults': str(status.fault_count if status else 0),
            'instrument_errors': ' | '.join(status.instrument_errors) if status else '',
            'late_schedules': str(status.late_schedules if status else 0),
            'measured_voltage': f'{status.measured_voltage:.4g} V' if status else 'nan',
            'measured_current': f'{status.measured_current:.4g} A' if status else 'nan',
            'trigger_lateness': f'{status.trigger_lateness * 1e3:.3f} ms' if status else 'nan',
        }
        if status is None:
            level = DiagnosticStatus.ERROR if self._configure_error else DiagnosticStatus.STALE
            message = (f'configure failed: {self._configure_error}' if self._configure_error
                       else f'{self._state}: no backend')
        elif self._latched:
            level, message = DiagnosticStatus.ERROR, f'output latched off: {self._latched}'
        elif not status.connected:
            level, message = DiagnosticStatus.ERROR, f'not connected: {status.fault or "connecting"}'
        elif status.fault or status.current_limited:
            level = DiagnosticStatus.WARN
            message = status.fault or 'supply in current limit'
        else:
            level, message = DiagnosticStatus.OK, f'{self._state}, output ' + (
                'running' if status.running else 'off')
        entry = DiagnosticStatus(level=level, name=f'{self.get_name()}: supply output',
                                 message=message, hardware_id=values['identity'] or values['resource'],
                                 values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[entry])
        array.header.stamp = _stamp(self._now_ns())
        self._diagnostics_pub.publish(array)


def _autostart(node: DriverNode) -> bool:
    """Configure and activate; False (logged) when a transition fails."""
    for name, transition in (('configure', node.trigger_configure),
                             ('activate', node.trigger_activate)):
        if transition() != TransitionCallbackReturn.SUCCESS:
            node.get_logger().error(f'autostart: {name} failed, exiting')
            return False
    return True


def main(args=None) -> int:
    """Spin until SIGINT/SIGTERM/SIGHUP; the output goes off on the way out.

    The shutdown transition (lifecycle) leaves the node finalized and still
    running, as a managed node should; only a signal ends the process.
    """
    exit_if_help(sys.argv if args is None else ['driver_node', *args], 'driver_node',
                 __doc__, ((name, spec[0], spec[1]) for name, spec in PARAMETERS.items()))
    stop_requested = StopFlag()

    def request_stop(signum, frame):
        stop_requested.set()

    for signum in STOP_SIGNALS:
        signal.signal(signum, request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = DriverNode()
    except (ValueError, ParameterException) as error:  # a parameter file or value refused
        print(f'driver_node: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    exit_code = 0
    try:
        if node.get_parameter('autostart').value and not _autostart(node):
            exit_code = 1
            stop_requested.set()
        while rclpy.ok() and not stop_requested.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        node.shutdown_output()
        with limited_teardown():
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
        ignore_stop_signals()  # a repeated Ctrl-C while the interpreter exits changes nothing
    return exit_code


if __name__ == '__main__':
    raise SystemExit(main())
