"""`driver_node`: the managed node between PWM commands and the programmable supply.

Safety model (README "Safety"): the output is on only while the node is
*active* and supervised: commands keep arriving (command_timeout), the link
to the output device is healthy and the device does what it was told. Any
loss of supervision turns the output off at once and *latches* it off: the
node deactivates itself (lifecycle `inactive`, supply_state `fault` with the
reason in `stop_reason`), so commands are refused until someone activates it
again (`capsubot driver activate`, `ros2 lifecycle set /driver_node activate`, or
`capsubot up` anew). A watchdog's reason names who published PWM commands then.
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

Topics (capsubot_common.topics): subscribes capsubot/pwm (PwmCommand); publishes
capsubot/schedule (VoltageSchedule) and capsubot/supply_state (SupplyState), both
latched, and /diagnostics. With the sim backend it also reads the simulator's
/diagnostics (a rejected schedule is a fault). The decisions live in core.DriverCore,
the instrument in backends/, the parameters and their rules in driver_parameters.py,
what it reports in driver_status.py and driver_messages.py; this module wires parameters,
topics, timers and the lifecycle (capsubot_common.lifecycle refuses invalid transitions).

Lockstep simulated time (a simulator with `pacing: lockstep` owns the clock;
capsubot_common.lockstep): the driver takes part. It acts on each PWM command at the
command's stamp and checks its watchdog at multiples of WATCHDOG_PERIOD of simulated time,
up to the progress of its commanders (lockstep_commands), so the watchdog counts
simulated time; its stops start schedule_lead_time after their stamp like its changes,
which it declares as its lookahead; schedule_lead_time may then only grow at run time.
"""
from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from capsubot_common import names, ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.lifecycle import GuardedLifecycleNode
from capsubot_common.node_main import run_node, spin_until_stopped
from capsubot_common.ros_lockstep import LockstepLink
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change
from capsubot_msgs.msg import PwmCommand

from .backend_setup import build_backend
from .backends import BackendStatus, OutputBackend, SimBackend
from .core import CommandRejected, DriverCore, ScheduleEvent
from .driver_messages import diagnostics_message, schedule_message, supply_state_message
from .driver_parameters import LIMIT_NAMES, PARAMETERS, limits, runtime_change_problem
from .driver_status import DriverReport
from .lockstep_commands import COMMAND, LockstepCommands
from .scpi.instrument_profiles import InstrumentError
from .scpi.transport import ConnectionFault
from .verdict import rearm_command

WATCHDOG_PERIOD = 0.02     # s of ROS time between watchdog checks
STATUS_POLL_PERIOD = 0.02  # s (steady clock) between backend status polls
DIAGNOSTICS_PERIOD = 1.0   # s (steady clock)
MAX_HELD_COMMANDS = 100  # commands held at clock 0 waiting for lockstep (then: rejected)
MAX_CONSECUTIVE_ERRORS = 3  # instrument errors in a row before the output is latched off
# Lockstep: a command stamped this far (ns) beyond the simulated time is on another clock.
FOREIGN_STAMP_NS = 60 * 1_000_000_000
SIMULATOR_DIAGNOSTIC_NAME = 'capsubot_sim: simulator'  # what sim_node names its status


class DriverNode(GuardedLifecycleNode):
    """Lifecycle node wiring DriverCore and an OutputBackend to ROS (see the module docstring)."""

    def __init__(self, argv: list[str], **kwargs):
        super().__init__('driver_node', **kwargs)
        declare_parameters(self, PARAMETERS, argv=argv)
        on_parameter_change(self, PARAMETERS, self._on_set_parameters)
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
        self._schedule_pub = ros_topics.publisher(self, topics.SCHEDULE)
        self._state_pub = ros_topics.publisher(self, topics.SUPPLY_STATE)
        self._diagnostics_pub = ros_topics.publisher(self, topics.DIAGNOSTICS_TOPIC)
        commands = ros_topics.subscription(self, topics.PWM, self._on_pwm)
        ros_topics.subscription(self, topics.DIAGNOSTICS_TOPIC, self._on_diagnostics)
        self._pwm_topic = commands.topic_name
        self._lockstep: LockstepLink | None = None
        self._lockstep_commands = LockstepCommands(round(WATCHDOG_PERIOD * 1e9))
        # Commands stamped on a simulated clock that came while this node's clock was at 0,
        # before the clock owner's first progress reached it (a commander in lockstep may have
        # seen it first: DDS keeps one writer's order, not several writers'); acted on once
        # lockstep starts, or as before (rejected) once /clock runs without it.
        self._held_commands: list[PwmCommand] = []
        if self.get_parameter('use_sim_time').value:
            self._lockstep = LockstepLink(
                self, inputs=(commands.topic_name,), outputs=(self._schedule_pub.topic_name,),
                lookahead_s=self._param('schedule_lead_time'),
                on_start=self._start_lockstep, act=self._lockstep_act)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = self.create_timer(WATCHDOG_PERIOD, self._on_watchdog_timer)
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

    def _values(self) -> dict:
        """The current parameter values, use_sim_time included."""
        return {name: self._param(name) for name in (*PARAMETERS.names, 'use_sim_time')}

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _emit(self, event: ScheduleEvent | None) -> None:
        """Hand `event` to the backend and publish it."""
        if event is None:
            return
        self._next_sequence = event.sequence + 1
        if self._backend is not None:
            self._backend.apply(event)
        self._schedule_pub.publish(schedule_message(
            event, self._core.step if self._core else self._param('step')))
        if self._lockstep is not None:
            self._lockstep.count(self._schedule_pub.topic_name)
        if event.pwm is None:
            self.get_logger().info(f'schedule {event.sequence}: output off ({event.reason})')
        self._state_changed = True

    def _force_off(self, reason: str, stop_reason: str) -> ScheduleEvent | None:
        if self._core is None:
            return None
        event = self._core.force_off(reason, self._now_ns(), stop_reason)
        self._stop_reason = stop_reason
        self._emit(event)
        return event

    def _wait_applied(self, event: ScheduleEvent | None, timeout: float) -> str:
        """Block (bounded) until the backend has applied `event` or lost the link; why the
        output off is not confirmed ('' when it is)."""
        if event is None or self._backend is None:
            return ''
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self._backend.status()
            if status.applied_sequence >= event.sequence:
                return ''
            if not status.connected:
                return (f'the link is down ({status.fault or "connecting"}); the output is '
                        'forced off on reconnection')
            time.sleep(0.005)
        return f"the supply did not confirm it within {timeout:.1f} s"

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
                                f're-arm it with `{rearm_command(self.get_namespace())}`')
        self._latch_event = event or self._force_off(schedule_reason, f'latched: {reason}')
        self._stop_reason = f'latched: {reason}'
        try:
            self.trigger_deactivate()
        finally:
            self._latch_event = None
        self._stop_reason = f'latched: {reason}'
        self._publish_state()

    # -- lifecycle -------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._configure_error = ''
        try:
            logger = self.get_logger()
            backend = build_backend(self._values(),
                                    topics.SCHEDULE.qualified(self.get_namespace()),
                                    log=lambda message: logger.info(message),
                                    warn=lambda message: logger.warning(message))
            core = DriverCore(
                step=self._param('step'), limits=limits(self._values()),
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
        self._publish_state()  # at once: the wait below may take a while
        problem = self._wait_applied(event, self._off_timeout())
        if problem:
            self.get_logger().error(f'deactivate: could not confirm the supply output off: {problem}')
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
        if self._lockstep is not None and self._lockstep.started:  # nothing more from here
            self._lockstep.report(self._lockstep_commands.done_ns, leaving=True)
        wait_for_acknowledgement(self._schedule_pub, 1.0)
        wait_for_acknowledgement(self._state_pub, 0.5)

    # -- callbacks -------------------------------------------------------
    def _on_pwm(self, msg: PwmCommand, info) -> None:
        if self._lockstep is not None:
            self._lockstep.taken(self._pwm_topic, info)
            if self._lockstep.running:
                self._lockstep_command(msg)
                self._lockstep.advance()
                return
            now = self._now_ns()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if now == 0 and 0 < stamp < FOREIGN_STAMP_NS and len(self._held_commands) < MAX_HELD_COMMANDS:
                self._held_commands.append(msg)  # stamped on a simulated clock that has begun
                return
            for held in self._held_commands:  # /clock runs without lockstep: as before
                self._handle_pwm(held, now)
            self._held_commands.clear()
        self._handle_pwm(msg, self._now_ns())

    def _lockstep_command(self, msg: PwmCommand) -> None:
        """Queue a command in lockstep at its stamp."""
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        book = self._lockstep.book
        if stamp > book.participants[book.clock_owner].done_until_ns + FOREIGN_STAMP_NS:
            # Stamped on another clock (a tool on the wall clock, not in the lockstep):
            # acted on at once, as it arrived.
            stamp = self._lockstep_commands.done_ns
        self._lockstep_commands.command(stamp, msg)

    def _handle_pwm(self, msg: PwmCommand, now: int) -> None:
        """Act on a PWM command at `now` (ns of the ROS clock; its stamp in lockstep)."""
        self._last_command_stamp = msg.header.stamp
        if self._state != 'active' or self._core is None:
            why = f'driver_node is {self._state}, not active: command ignored'
            if self._latched:
                why = (f'driver_node is {self._state}: output latched off ({self._latched}); '
                       f're-arm it with `{rearm_command(self.get_namespace())}`: command ignored')
            elif self._configure_error and self._state == 'unconfigured':
                why += f' (configure failed: {self._configure_error})'
            if msg.amplitude == 0.0:  # a stop while off needs no complaint
                self._last_rejection = ''
                self._state_changed = True
                return
            self._reject(why)
            return
        if now == 0 and not (self._lockstep is not None and self._lockstep.started):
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

    def _start_lockstep(self, start_ns: int) -> None:
        """Lockstep begins: the watchdog is checked up to the commanders' progress instead."""
        self._watchdog_timer.cancel()
        self._lockstep_commands.start(start_ns)
        for held in self._held_commands:
            self._lockstep_command(held)
        self._held_commands.clear()

    def _lockstep_act(self, horizon_ns: int) -> int:
        """Lockstep: the commands and watchdog checks up to the horizon; how far it is done."""
        if self._core is not None:
            self._core.stops_after_lead = True
        for kind, at_ns, msg in self._lockstep_commands.due(horizon_ns):
            if kind == COMMAND:
                self._handle_pwm(msg, at_ns)
            else:
                self._check_watchdog(at_ns)
        return self._lockstep_commands.done_ns

    def _on_watchdog_timer(self) -> None:
        self._check_watchdog(self._now_ns())

    def _check_watchdog(self, now: int) -> None:
        if self._core is None:
            return
        event = self._core.check_watchdog(now)
        if event is None:
            return
        reason = f'{self._core.stop_reason} ({self._commanders()})'
        self._stop_reason = reason
        self._emit(event)
        self._latch(reason, event.reason, event)

    def _commanders(self) -> str:
        """Who publishes PWM commands now: whose silence a watchdog stop is."""
        topic = topics.PWM.qualified(self.get_namespace())
        publishers = sorted({names.qualify(info.node_name, info.node_namespace)
                             for info in self.get_publishers_info_by_topic(topic)})
        if not publishers:
            return f'no publisher on {topic} any more'
        return f'publishing on {topic}: {", ".join(publishers)}'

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
                f'a schedule started late ({status.late_schedules} so far, the last '
                f'{status.trigger_lateness * 1e3:.1f} ms): {status.late_cause}',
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
        values = self._values()
        problem = runtime_change_problem(values, updates)
        if (not problem and self._lockstep is not None and self._lockstep.started
                and 'schedule_lead_time' in updates
                and updates['schedule_lead_time'] < values['schedule_lead_time']):
            problem = ('schedule_lead_time may only grow in lockstep simulated time (the '
                       'simulator already runs the lead it was promised ahead)')
        if problem:
            self.get_logger().warning(f'parameter change refused: {problem}')
            return SetParametersResult(successful=False, reason=problem)
        new_limits = limits(values, updates)
        core = self._core
        if core is not None:
            core.command_timeout = float(updates.get('command_timeout', core.command_timeout))
            core.lead_time = float(updates.get('schedule_lead_time', core.lead_time))
            if any(name in updates for name in LIMIT_NAMES):
                event = core.set_limits(new_limits, self._now_ns())
                if event is not None:
                    self._stop_reason = core.stop_reason
                    self._emit(event)
        if self._lockstep is not None and 'schedule_lead_time' in updates:
            self._lockstep.lookahead_ns = round(float(updates['schedule_lead_time']) * 1e9)
        if self._backend is not None and ('max_voltage' in updates or 'max_current' in updates):
            self._backend.set_limits(new_limits.max_voltage,
                                     float(updates.get('max_current', self._param('max_current'))))
        self._state_changed = True
        return SetParametersResult(successful=True)

    # -- state and diagnostics -------------------------------------------
    def _backend_status(self) -> BackendStatus | None:
        return self._backend.status() if self._backend is not None else None

    def _report(self, status: BackendStatus | None) -> DriverReport:
        return DriverReport(self._state, self._latched, self._configure_error, status,
                            self._values(), self._rejections, self._last_rejection,
                            self._stop_reason)

    def _publish_state(self, status: BackendStatus | None = None) -> None:
        status = status or self._backend_status()
        now = self._now_ns()
        self._state_pub.publish(supply_state_message(
            self._report(status), now, topics.SCHEDULE.qualified(self.get_namespace()),
            self._core.in_effect(now) if self._core else None, self._last_command_stamp))
        self._state_changed = False
        self._last_state_key = (status, self._state, self._stop_reason, self._last_rejection)
        self._next_state_publish = time.monotonic() + self._state_period

    def _publish_diagnostics(self) -> None:
        self._diagnostics_pub.publish(diagnostics_message(
            self._report(self._backend_status()), self.get_fully_qualified_name(), self._now_ns()))


def _spin(node: DriverNode, executor, stop) -> int:
    """Configure and activate with autostart (exit 1, logged, when a transition fails), then
    serve until a stop request: the shutdown transition leaves the node finalized and still
    running, as a managed node should; only a signal ends the process."""
    if node.get_parameter('autostart').value:
        for name, transition in (('configure', node.trigger_configure),
                                 ('activate', node.trigger_activate)):
            if transition() != TransitionCallbackReturn.SUCCESS:
                node.get_logger().error(f'autostart: {name} failed, exiting')
                return 1
    return spin_until_stopped(node, executor, stop)


def _finish(node: DriverNode, code: int) -> None:
    node.shutdown_output()  # the output goes off on the way out


def main(args=None) -> int:
    """Run driver_node until SIGINT/SIGTERM/SIGHUP (capsubot_common.node_main)."""
    return run_node('driver_node', lambda start: DriverNode(start.argv), args=args,
                    summary=__doc__, parameters=PARAMETERS, spin=_spin, finish=_finish)


if __name__ == '__main__':
    raise SystemExit(main())
