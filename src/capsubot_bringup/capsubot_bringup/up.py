"""`capsubot up`: the whole suite as separate processes, stopped in order.

Starts recorder (if asked), simulator (sim backend), driver and controller
with their parameter files (see plan.py), waits until each node is on the
graph, configures and activates the driver through its lifecycle services,
echoes every node's output prefixed by its name, and on Ctrl-C / SIGTERM or
when any node dies stops them in a safe order: controller, driver
(deactivated first, so the supply output goes off), simulator, recorder (the
bag is closed last so it holds the final output-off state).
"""
from __future__ import annotations

import math
import pathlib
import signal
import sys
import threading
import time

from capsubot_bringup.keep_up import KeepUpMonitor
from capsubot_bringup.plan import NodeSpec, UpOptions, config_directory, plan, ros_arguments
from capsubot_bringup.supervisor import Supervisor

STOP_ORDER = ('controller_node', 'driver_node', 'sim_node', 'recorder')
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
KEEP_UP_LOG_INTERVAL = 10.0  # s: each kind of problem is logged at most this often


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
    """The `capsubot up` process's own ROS node: graph checks, lifecycle, safety."""

    def __init__(self):
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        self._rclpy = rclpy
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node('capsubot_up')

    def node_ready(self, spec: NodeSpec) -> bool:
        """On the graph, and subscribed to each input topic the spec names (the recorder:
        every topic of the suite, so it misses nothing from the first message on)."""
        if spec.name not in self.node.get_node_names():
            return False
        return all(any(info.node_name == spec.name for info in
                       self.node.get_subscriptions_info_by_topic(topic))
                   for topic in spec.ready_subscriptions)

    def change_driver_state(self, transition_id: int, label: str, timeout: float = 10.0) -> bool:
        """Ask the driver's lifecycle service for a transition; True on success."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        client = self.node.create_client(ChangeState, '/driver_node/change_state')
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return False
            future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id,
                                                                                label=label)))
            self._rclpy.spin_until_future_complete(self.node, future, timeout_sec=timeout)
            return bool(future.done() and future.result() and future.result().success)
        finally:
            self.node.destroy_client(client)

    def publish_output_off(self) -> bool:
        """Latch an output-off schedule for the simulator when the driver cannot.

        True when every subscriber (the simulator) acknowledged it.
        """
        from capsubot_msgs.msg import VoltageSchedule
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publisher = self.node.create_publisher(VoltageSchedule, '/capsubot/schedule', qos)
        message = VoltageSchedule(output_enabled=False, step=0.001, reason='driver died')
        message.header.stamp = self.node.get_clock().now().to_msg()
        message.sequence = 2 ** 63
        publisher.publish(message)
        from rclpy.duration import Duration
        return publisher.wait_for_all_acked(Duration(seconds=2.0))

    def watch_keeping_up(self, monitor: KeepUpMonitor) -> None:
        """Feed `monitor` from the simulator's diagnostics, the schedules and the controller."""
        from capsubot_msgs.msg import ControllerStatus, VoltageSchedule
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        def on_diagnostics(array) -> None:
            for status in array.status:
                if status.name == SIMULATOR_DIAGNOSTIC:
                    monitor.simulator_diagnostics({kv.key: kv.value for kv in status.values})

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        self.node.create_subscription(
            VoltageSchedule, '/capsubot/schedule',
            lambda msg: monitor.schedule(msg.output_enabled, msg.reason), latched)
        self.node.create_subscription(
            ControllerStatus, '/capsubot/controller_status',
            lambda msg: monitor.controller_status(
                msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.message), 10)
        self._keep_up_pub = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def publish_keep_up(self, monitor: KeepUpMonitor) -> None:
        """The monitor's verdict on /diagnostics (OK, or WARN with each problem)."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        status = DiagnosticStatus(
            name=KEEP_UP_DIAGNOSTIC, hardware_id='capsubot_up',
            level=DiagnosticStatus.OK if monitor.keeping_up else DiagnosticStatus.WARN,
            message=monitor.summary(),
            values=[KeyValue(key=p.key, value=f'{p.count} time(s), worst {p.worst:.3g}: {p.text}')
                    for p in monitor.problems.values()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self._keep_up_pub.publish(array)

    def spin_once(self, timeout: float) -> None:
        self._rclpy.spin_once(self.node, timeout_sec=timeout)

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown()


def run(options: UpOptions, out=sys.stdout) -> int:
    """Run the suite until Ctrl-C / SIGTERM or a node dies; return the exit code."""
    specs = plan(options, config_directory())
    stop_requested = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop_requested.set())

    def say(text: str) -> None:
        out.write(f'[up] {text}\n')
        out.flush()

    supervisor = Supervisor(out)
    session = SuiteSession()
    monitor = KeepUpMonitor(options.sim_time, options.real_time_factor)
    watching = False
    dead = None
    failed = False
    driver_active = False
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
                from lifecycle_msgs.msg import Transition
                if not (session.change_driver_state(Transition.TRANSITION_CONFIGURE, 'configure')
                        and session.change_driver_state(Transition.TRANSITION_ACTIVATE, 'activate')):
                    say('driver_node could not be configured and activated; stopping the suite')
                    dead = supervisor.first_unexpected_exit()
                    failed = True
                    break
                driver_active = True
                say('driver_node activated: supply output under control')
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
        _shutdown(supervisor, session, options, driver_active, say)
    return 1 if dead or failed else 0


def _watch(supervisor: Supervisor, session: SuiteSession, monitor: KeepUpMonitor,
           stop_requested: threading.Event, say):
    """Until a stop is asked for or a node dies (returned): serve the keep-up monitor."""
    next_publish = time.monotonic()
    last_said: dict[str, float] = {}
    while not stop_requested.is_set():
        dead = supervisor.first_unexpected_exit()
        if dead:
            return dead
        session.spin_once(0.1)
        now = time.monotonic()
        for problem in monitor.take_new():
            if now - last_said.get(problem.key, -math.inf) >= KEEP_UP_LOG_INTERVAL:
                last_said[problem.key] = now
                say(f'warning: cannot keep up: {problem.text} ({problem.count} so far)')
        if now >= next_publish:
            next_publish = now + KEEP_UP_PUBLISH_INTERVAL
            session.publish_keep_up(monitor)
    return None


def _shutdown(supervisor: Supervisor, session: SuiteSession, options: UpOptions,
              driver_active: bool, say) -> None:
    """Controller, then the driver's output off, then the rest; recorder last."""
    from lifecycle_msgs.msg import Transition
    supervisor.stop(['controller_node'])
    driver_alive = any(c.name == 'driver_node' and c.running for c in supervisor.children)
    output_off = False
    if driver_alive and driver_active:
        output_off = session.change_driver_state(Transition.TRANSITION_DEACTIVATE, 'deactivate',
                                                 timeout=5.0)
        say('driver_node deactivated: output off' if output_off
            else 'driver_node did not confirm deactivation')
    supervisor.stop(['driver_node'])
    if not output_off and options.backend == 'sim':
        acknowledged = session.publish_output_off()
        say('published an output-off schedule for the simulator' +
            ('' if acknowledged else ' (not acknowledged: check the simulator)'))
    codes = supervisor.stop_all(STOP_ORDER)
    session.close()
    say('stopped (exit codes): ' + ', '.join(f'{name} {codes[name]}' for name in STOP_ORDER
                                             if name in codes))
