"""`capsubot up`: the whole suite as separate processes, stopped in order.

Starts recorder (if asked), controller, tracker and simulated camera (if asked),
simulator (sim backend) and driver with their parameter files (see plan.py),
waits until each node is on the graph, configures and activates the driver
through its lifecycle services and counts the suite ready only once every node
is usable: the driver reports (supply_state) the supply connected and itself
active, and the controller's status says it has a map to drive by (else the
start fails with its reason). It echoes every node's output prefixed by its
name and reports the driver latching its output off. On Ctrl-C, SIGTERM or
SIGHUP (terminal closed), or when any node dies, it stops them in a safe order:
controller, driver (deactivated first, so the supply output goes off),
simulator, simulated camera and tracker, recorder (the bag is closed last so it
holds the final output-off state), and says what it verified: the driver's
report, and with a real supply the supply's own answer, asked directly once the
driver has let go of it (or, if the driver died, after sending it the off
commands). The children get SIGTERM from the kernel if `capsubot up` itself is
killed. Its own node (`capsubot_up`) runs under capsubot_common.node_main.run_node.
"""
from __future__ import annotations

import math
import pathlib
import sys
import time

from capsubot_bringup.keep_up import KeepUpMonitor
from capsubot_bringup.plan import NodeSpec, UpOptions, config_directory, plan, resolved_parameters, ros_arguments
from capsubot_bringup.supervisor import Supervisor, write_safely
from capsubot_common import names, ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node
from capsubot_common.signals import StopFlag
from capsubot_controller.defaults import NO_USABLE_MAP
from capsubot_driver.verdict import rearm_command

STOP_ORDER = ('controller_node', 'driver_node', 'sim_node', 'camera_sim_node', 'tracker_node',
              'recorder')
# Stopped together once the output is off; the recorder after them, so it misses nothing.
AFTER_OUTPUT_OFF = ('controller_node', 'driver_node', 'sim_node', 'camera_sim_node', 'tracker_node')
# A node that is not ready yet is waited for as long as it works: it prints
# (e.g. the controller's map-build progress) or its processes use CPU (e.g.
# compiling the model kernels). Idle and silent for this long while not
# ready, it is taken for hung and the suite stops.
NODE_STALL_TIMEOUT = 60.0  # s
STALL_CPU_SECONDS = 0.5  # s of CPU per WAITING_REPORT_INTERVAL that count as working
WAITING_REPORT_INTERVAL = 10.0  # s between "still waiting for" lines
SIMULATOR_DIAGNOSTIC = 'capsubot_sim: simulator'  # the status name sim_node publishes
KEEP_UP_DIAGNOSTIC = 'capsubot_up: keeping up with the clock'
KEEP_UP_PUBLISH_INTERVAL = 1.0  # s between /diagnostics verdicts
KEEP_UP_LOG_INTERVAL = 60.0  # s: after its first time, each kind of problem is logged at most
                             # this often, with how often it came meanwhile (the summary at the
                             # end has them all)
SUPPLY_READY_TIMEOUT = 10.0  # s for the driver to report the supply connected once active
CONTROLLER_STATUS_TIMEOUT = 30.0  # s for the controller's first status once the clock runs


def executable_path(spec: NodeSpec) -> pathlib.Path:
    """Where `ros2 run <package> <executable>` would find the node."""
    from ament_index_python.packages import get_package_prefix
    return pathlib.Path(get_package_prefix(spec.package)) / 'lib' / spec.package / spec.executable


class StartProgress:
    """Whether a node that is not ready yet is still working (printing or computing)."""

    STALLED = 'stalled'

    def __init__(self, child, now: float | None = None):
        self.child = child
        self.started = self.last_work = self.last_check = (
            time.monotonic() if now is None else now)
        self.cpu = child.cpu_seconds()

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def check(self, now: float) -> str:
        """'' while nothing to say, a progress line every WAITING_REPORT_INTERVAL, or STALLED."""
        if now - self.last_check < WAITING_REPORT_INTERVAL:
            return ''
        cpu = self.child.cpu_seconds()
        used, self.cpu, self.last_check = cpu - self.cpu, cpu, now
        if used >= STALL_CPU_SECONDS:
            self.last_work = now
        if now - max(self.last_work, self.child.last_output) > NODE_STALL_TIMEOUT:
            return self.STALLED
        last = self.child.lines[-1].strip() if self.child.lines else 'nothing yet'
        return (f'{now - self.started:.0f} s, {cpu:.0f} s of CPU so far; it last said: {last}')


class SuiteSession:
    """The `capsubot up` process's own ROS node, in the suite's namespace: graph checks,
    lifecycle, supply state."""

    def __init__(self, node, executor):
        self.node, self.executor = node, executor
        self.namespace = node.get_namespace()
        self.supply_states: list = []
        self.controller_statuses: list = []
        ros_topics.subscription(node, topics.SUPPLY_STATE, self.supply_states.append)
        ros_topics.subscription(node, topics.CONTROLLER_STATUS, self.controller_statuses.append)

    def spin(self, timeout: float = 0.0) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def supply_state(self):
        """The driver's latest supply_state, None before the first."""
        return self.supply_states[-1] if self.supply_states else None

    def wait_supply_state(self, predicate, timeout: float):
        """The first supply_state (from the latest on) for which `predicate` holds, or None."""
        first = max(0, len(self.supply_states) - 1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for state in self.supply_states[first:]:
                if predicate(state):
                    return state
            self.spin(0.05)
        return None

    def controller_problem(self, timeout: float) -> str:
        """Why the controller is not usable ('' once its status says it has a map)."""
        deadline = time.monotonic() + timeout
        while not self.controller_statuses:
            if time.monotonic() > deadline:
                return f'published no status within {timeout:.0f} s'
            self.spin(0.05)
        message = self.controller_statuses[-1].message
        return message if message.startswith(NO_USABLE_MAP) else ''

    def node_ready(self, spec: NodeSpec) -> bool:
        """On the graph, and subscribed to each input topic the spec names (the recorder:
        every topic of the suite, so it misses nothing from the first message on)."""
        self.spin()
        if (spec.name, spec.namespace) not in self.node.get_node_names_and_namespaces():
            return False
        return all(any((info.node_name, info.node_namespace) == (spec.name, spec.namespace)
                       for info in self.node.get_subscriptions_info_by_topic(topic))
                   for topic in spec.ready_subscriptions)

    def _call(self, srv_type, name: str, request, timeout: float):
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            future = client.call_async(request)
            self.executor.spin_until_future_complete(future, timeout_sec=timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def change_driver_state(self, transition_id: int, label: str, timeout: float = 10.0) -> bool:
        """Ask the driver's lifecycle service for a transition; True on success."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        result = self._call(ChangeState, names.DRIVER_NODE + '/change_state',  # in our namespace
                            ChangeState.Request(transition=Transition(id=transition_id, label=label)),
                            timeout)
        return bool(result and result.success)

    def driver_lifecycle_state(self, timeout: float = 5.0) -> str:
        """'active', 'inactive', ... or '' when the driver does not answer."""
        from lifecycle_msgs.srv import GetState
        result = self._call(GetState, names.DRIVER_NODE + '/get_state', GetState.Request(), timeout)
        return result.current_state.label if result else ''

    def publish_output_off(self) -> bool:
        """Latch an output-off schedule for the simulator when the driver cannot.

        True when every subscriber (the simulator) acknowledged it.
        """
        from capsubot_msgs.msg import VoltageSchedule
        publisher = ros_topics.publisher(self.node, topics.SCHEDULE)
        message = VoltageSchedule(output_enabled=False, step=0.001, reason='driver died')
        message.header.stamp = self.node.get_clock().now().to_msg()
        message.sequence = topics.SUBSTITUTE_SCHEDULE_SEQUENCE
        publisher.publish(message)
        return wait_for_acknowledgement(publisher, 2.0)

    def watch_keeping_up(self, monitor: KeepUpMonitor) -> None:
        """Feed `monitor` from the simulator's diagnostics, the schedules and the controller."""
        def on_diagnostics(array) -> None:
            for status in array.status:  # /diagnostics is global: our simulator's only
                if (status.name == SIMULATOR_DIAGNOSTIC
                        and names.namespace_of(status.hardware_id) == self.namespace):
                    monitor.simulator_diagnostics({kv.key: kv.value for kv in status.values})

        ros_topics.subscription(self.node, topics.DIAGNOSTICS_TOPIC, on_diagnostics)
        ros_topics.subscription(self.node, topics.SCHEDULE,
                                lambda msg: monitor.schedule(msg.output_enabled, msg.reason))
        ros_topics.subscription(
            self.node, topics.CONTROLLER_STATUS,
            lambda msg: monitor.controller_status(
                msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.message))
        self._keep_up_pub = ros_topics.publisher(self.node, topics.DIAGNOSTICS_TOPIC)

    def publish_keep_up(self, monitor: KeepUpMonitor) -> None:
        """The monitor's verdict on /diagnostics (OK, or WARN with each problem)."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        status = DiagnosticStatus(
            name=KEEP_UP_DIAGNOSTIC, hardware_id=self.node.get_fully_qualified_name(),
            level=DiagnosticStatus.OK if monitor.keeping_up else DiagnosticStatus.WARN,
            message=monitor.summary(),
            values=[KeyValue(key=p.key, value=f'{p.count} time(s), worst {p.worst:.3g}: {p.text}')
                    for p in monitor.problems.values()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self._keep_up_pub.publish(array)


def _describe(state) -> str:
    """A supply_state in words: what the output does."""
    if state is None:
        return 'no supply_state from driver_node'
    words = [f'state {state.state}', 'connected' if state.connected else 'NOT connected',
             'output ' + ('on' if state.output_enabled else 'off'),
             'running' if state.running else 'not running']
    if state.measured_voltage == state.measured_voltage:  # not NaN
        words.append(f'measured {state.measured_voltage:.3f} V')
    if state.stop_reason:
        words.append(f'stop reason: {state.stop_reason}')
    return ', '.join(words)


def run(options: UpOptions, out=sys.stdout) -> int:
    """Run the suite until Ctrl-C / SIGTERM / SIGHUP or a node dies; return the exit code."""
    try:
        specs = plan(options, config_directory())
    except ValueError as error:
        write_safely(out, f'[up] error: {error}\n')
        return 2
    from rclpy.node import Node

    def create(start):
        return Node('capsubot_up', namespace=options.namespace)

    def spin(node, executor, stop) -> int:
        return _run_suite(SuiteSession(node, executor), specs, options, stop, out)

    return run_node('capsubot up', create, spin=spin)


def _run_suite(session: SuiteSession, specs: list[NodeSpec], options: UpOptions,
               stop_requested: StopFlag, out) -> int:
    """Start the nodes in order, watch them, stop them in order; the exit code."""
    def say(text: str) -> None:
        write_safely(out, f'[up] {text}\n')

    supervisor = Supervisor(out)
    monitor = KeepUpMonitor(options.sim_time, options.real_time_factor)
    watching = False
    dead = None
    failed = False
    driver_spec = next(spec for spec in specs if spec.lifecycle)
    try:
        for spec in specs:
            command = [str(executable_path(spec)), *ros_arguments(spec)]
            child = supervisor.start(spec.name, command)
            progress = StartProgress(child)
            while not session.node_ready(spec):
                dead = supervisor.first_unexpected_exit()
                if dead or stop_requested.is_set():
                    break
                report = progress.check(time.monotonic())
                if report == StartProgress.STALLED:
                    say(f'{spec.name} is not ready after {progress.elapsed():.0f} s and has '
                        f'neither printed nor computed for {NODE_STALL_TIMEOUT:.0f} s; '
                        'stopping the suite')
                    failed = True
                    break
                if report:
                    say(f'waiting for {spec.name}: {report}')
                time.sleep(0.05)
            if dead or failed or stop_requested.is_set():
                break
            say(f'{spec.name} is up (pid {child.process.pid})')
            if spec.lifecycle:
                failed = not _activate_driver(session, options, say)
                dead = supervisor.first_unexpected_exit()
                if failed:
                    break
        if not (dead or failed or stop_requested.is_set()):
            problem = session.controller_problem(CONTROLLER_STATUS_TIMEOUT)
            if problem:
                say(f'controller_node is not usable: {problem}; stopping the suite')
                failed = True
        if not (dead or failed or stop_requested.is_set()):
            say('suite ready (Ctrl-C stops it: output off, recording closed)')
            session.watch_keeping_up(monitor)  # from now on: start-up is not falling behind
            watching = True
            dead = _watch(supervisor, session, monitor, stop_requested, say)
        if dead:
            say(f'node {dead.name} died (exit code {dead.returncode}); stopping the suite '
                'with the output off')
    finally:
        if watching:
            say(monitor.summary())
        _shutdown(supervisor, session, options, driver_spec, say)
    return 1 if dead or failed else 0


def _activate_driver(session: SuiteSession, options: UpOptions, say) -> bool:
    """Configure and activate; True once the driver reports the supply connected and active."""
    from lifecycle_msgs.msg import Transition
    if not session.change_driver_state(Transition.TRANSITION_CONFIGURE, 'configure'):
        state = session.wait_supply_state(lambda s: bool(s.fault), 2.0) or session.supply_state()
        say('driver_node could not be configured' + (f': {state.fault}' if state and state.fault
                                                     else '') + '; stopping the suite')
        return False
    if not session.change_driver_state(Transition.TRANSITION_ACTIVATE, 'activate'):
        say('driver_node could not be activated; stopping the suite')
        return False
    state = session.wait_supply_state(lambda s: s.state == 'active' and s.connected,
                                      SUPPLY_READY_TIMEOUT)
    if state is None:
        say(f'driver_node did not report the supply connected and active within '
            f'{SUPPLY_READY_TIMEOUT:.0f} s ({_describe(session.supply_state())}); stopping the suite')
        return False
    where = state.identity or state.resource
    say(f'driver_node active: {where} connected ({state.resource}), output off until commanded')
    return True


def _watch(supervisor: Supervisor, session: SuiteSession, monitor: KeepUpMonitor,
           stop_requested: StopFlag, say):
    """Until a stop is asked for or a child dies (returned): report the driver latching its
    output off, and serve the keep-up monitor (log each new problem, publish its verdict)."""
    reported = ['']
    next_publish = [time.monotonic()]
    last_said: dict[str, tuple[float, int]] = {}  # problem key: (when, its count then)

    def should_stop() -> bool:
        session.spin(0.1)  # returns after one callback: called again at once while work waits
        state = session.supply_state()
        latched = state.stop_reason if state is not None and state.state == 'fault' else ''
        if latched != reported[0]:
            reported[0] = latched
            if latched:
                say(f'driver_node {latched}; output off until re-armed: '
                    f'{rearm_command(session.namespace)}')
        now = time.monotonic()
        for problem in monitor.take_new():
            when, count = last_said.get(problem.key, (-math.inf, 0))
            if now - when >= KEEP_UP_LOG_INTERVAL:
                last_said[problem.key] = (now, problem.count)
                since = (f', {problem.count - count} in the last {now - when:.0f} s'
                         if count else '')
                say(f'warning: cannot keep up: {problem.text} ({problem.count} so far{since})')
        if now >= next_publish[0]:
            next_publish[0] = now + KEEP_UP_PUBLISH_INTERVAL
            session.publish_keep_up(monitor)
        return stop_requested.is_set()
    return supervisor.watch(should_stop, interval=0.0)


def _shutdown(supervisor: Supervisor, session: SuiteSession, options: UpOptions,
              driver_spec: NodeSpec, say) -> None:
    """Controller, then the driver's output off, then the rest; recorder last; report.

    The controller is asked to stop (it sends a stop) while the driver is
    deactivated; the nodes then end together, the recorder last.
    """
    from lifecycle_msgs.msg import Transition
    supervisor.begin_stop(['controller_node'])
    started = any(c.name == 'driver_node' for c in supervisor.children)
    driver_alive = any(c.name == 'driver_node' and c.running for c in supervisor.children)
    verified = []
    if driver_alive:
        lifecycle = session.driver_lifecycle_state()
        if lifecycle == 'active':
            if not session.change_driver_state(Transition.TRANSITION_DEACTIVATE, 'deactivate',
                                               timeout=5.0):
                say('driver_node did not confirm deactivation')
        state = session.wait_supply_state(lambda s: s.state != 'active' and not s.output_enabled,
                                          3.0)
        verified.append(f'driver_node reports the output off ({_describe(state)})' if state else
                        f'driver_node did NOT report the output off ({_describe(session.supply_state())})')
    supervisor.begin_stop(AFTER_OUTPUT_OFF)
    supervisor.stop(AFTER_OUTPUT_OFF)
    if started and options.backend == 'scpi':
        verified.append(_check_supply_directly(driver_spec, driver_alive, say))
    elif started and not driver_alive:
        acknowledged = session.publish_output_off()
        verified.append('published an output-off schedule for the simulator' +
                        (', acknowledged' if acknowledged else ' (not acknowledged: check the simulator)'))
    codes = supervisor.stop_all(STOP_ORDER)
    for line in verified:
        say(f'verified: {line}')
    say('stopped (exit codes): ' + ', '.join(f'{name} {codes[name]}' for name in STOP_ORDER
                                             if name in codes))


def _check_supply_directly(driver_spec: NodeSpec, driver_was_alive: bool, say) -> str:
    """Ask the supply itself, now that the driver let go of it; turn it off if the driver died."""
    from capsubot_driver.scpi.direct import output_off_directly
    try:
        parameters = resolved_parameters(driver_spec)
    except (OSError, ValueError) as error:
        return f'the supply could not be checked: {error}'
    if not driver_was_alive:
        say(f'driver_node is gone: turning the supply output off directly ({parameters.get("resource")})')
    off, text = output_off_directly(parameters, turn_off=not driver_was_alive)
    if not off and driver_was_alive:  # not confirmed: send the off commands after all
        off, text = output_off_directly(parameters, turn_off=True)
    if not off:
        delay = parameters.get('instrument_watchdog_delay', 0)
        text += (f'; the supply\'s own I/O watchdog ({delay:g} s) turns the output off' if delay
                 else '; CHECK THE SUPPLY: its I/O watchdog is not armed')
    return text
