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

import pathlib
import signal
import sys
import threading
import time

from capsubot_bringup.plan import NodeSpec, UpOptions, config_directory, plan, ros_arguments
from capsubot_bringup.supervisor import Supervisor

STOP_ORDER = ('controller_node', 'driver_node', 'sim_node', 'recorder')
NODE_START_TIMEOUT = 120.0  # s; the first start on a fresh clone compiles the model kernel


def executable_path(spec: NodeSpec) -> pathlib.Path:
    """Where `ros2 run <package> <executable>` would find the node."""
    from ament_index_python.packages import get_package_prefix
    return pathlib.Path(get_package_prefix(spec.package)) / 'lib' / spec.package / spec.executable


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
    dead = None
    failed = False
    driver_active = False
    try:
        for spec in specs:
            command = [str(executable_path(spec)), *ros_arguments(spec)]
            child = supervisor.start(spec.name, command)
            deadline = time.monotonic() + NODE_START_TIMEOUT
            while not session.node_ready(spec):
                dead = supervisor.first_unexpected_exit()
                if dead or stop_requested.is_set():
                    break
                if time.monotonic() > deadline:
                    say(f'{spec.name} was not ready within {NODE_START_TIMEOUT:.0f} s; '
                        'stopping the suite')
                    failed = True
                    break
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
            dead = supervisor.watch(stop_requested.is_set)
        if dead:
            say(f'node {dead.name} died (exit code {dead.returncode}); stopping the suite '
                'with the output off')
    finally:
        _shutdown(supervisor, session, options, driver_active, say)
    return 1 if dead or failed else 0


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
