"""`capsubot drive`: velocity commands on /cmd_vel from a profile or the keyboard.

Publishes geometry_msgs/Twist (linear.x in m/s) at a steady rate, so the
controller's command timeout never fires while driving; at the end (or on
Ctrl-C, SIGTERM, SIGHUP) it sends zero velocity and exits only once every
matched subscriber (controller, recorder) has acknowledged it, or says that one
did not. A profile starts once the controller listens (the node subscribing to
cmd_vel that publishes controller_status), and a running recorder too; it follows
the driver's verdict (capsubot_driver.verdict): the driver leaving its active state
or rejecting a command ends the profile with exit code 1, naming the stretch lost.
With --sim-time the profile's durations are simulated seconds (the node follows
/clock); once the clock owner is gone or every /cmd_vel subscriber has left
(capsubot_common.clock_watch), it says so and exits 1 within a few wall seconds.
Against a lockstep simulator it takes part in the lockstep (capsubot_common.lockstep):
it sends at exact instants of simulated time and counts as delivered once every
participant is done past its final stop. With --namespace NS it drives the robot of
the suite under NS (NS/cmd_vel). capsubot_common.node_main runs the node (exit code
130 when stopped by a signal).
"""
from __future__ import annotations

import select
import sys
import termios
import time
import tty

from capsubot_bringup.velocity_profile import Stretch, profile_duration, stretch_at, stretch_label
from capsubot_common import names, ros_topics, topics
from capsubot_common.clock_watch import ClockWatch
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import LockstepCommander
from capsubot_driver.verdict import VerdictFollower, rearm_command

DELIVERY_TIMEOUT_S = 5.0
"""Longest wait (s) for every /cmd_vel subscriber to acknowledge the final 0 m/s."""
KEY_HELP = ('keys: w/up faster forward, s/down faster backward, space or 0 stop, '
            'q quit (Ctrl-C too)')
INTERRUPTED_EXIT = 130  # stopped by a signal, as a shell reports Ctrl-C


class CmdVelPublisher:
    """cmd_vel (in the node's namespace) from a small rclpy node, on its ROS clock."""

    def __init__(self, node, executor, stop):
        from geometry_msgs.msg import Twist
        self.node, self.executor, self.stop = node, executor, stop
        self._twist = Twist
        self.publisher = ros_topics.publisher(node, topics.CMD_VEL)
        self.topic = self.publisher.topic_name
        self.sim_time = bool(node.get_parameter('use_sim_time').value)
        self.verdict = VerdictFollower(any_rejection=True)  # the controller commands for us
        ros_topics.subscription(node, topics.SUPPLY_STATE, self.verdict.observe)
        self.lost = ''  # why the suite counts as gone (lost_suite)
        self._clock_watch = ClockWatch()
        if self.sim_time:
            ros_topics.subscription(node, topics.CLOCK_TOPIC, lambda _: self._clock_watch.tick())
        self.lockstep = (LockstepCommander(node, (self.topic,), self.spin_for, stop)
                         if self.sim_time else None)
        self.next_send_ns = 0  # lockstep: the instant the next message is for

    @property
    def in_lockstep(self) -> bool:
        return self.lockstep is not None and self.lockstep.active

    def lost_suite(self) -> str:
        """With simulated time: why the clock owner or the subscribers count as gone ('' while
        they are there); remembered in `lost`."""
        if self.sim_time and not self.lost:
            self.lost = self._clock_watch.problem(self.node.count_publishers(names.CLOCK),
                                                  self.node.count_subscribers(self.topic), self.topic)
        return self.lost

    def now(self) -> float:
        """Seconds on the node's clock (simulated time with --sim-time)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def spin_for(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def wait_for_clock(self, timeout: float) -> bool:
        """With simulated time, wait until /clock has started, or a lockstep clock owner has
        reported (or a stop is asked for)."""
        deadline = time.monotonic() + timeout
        while self.sim_time and not self.in_lockstep and not self.stop.is_set():
            if self.now() != 0.0 and not self.lockstep.owner_on_graph():
                break
            if time.monotonic() > deadline:
                return False
            self.spin_for(0.05)
        return True

    def missing_subscribers(self, nodes: list[str]) -> list[str]:
        """Who of `nodes` does not subscribe to cmd_vel yet; without `nodes`, the controller (by
        its role: a subscriber that publishes controller_status) and each recorder running in
        the namespace."""
        subscribers = {(info.node_name, info.node_namespace)
                       for info in self.node.get_subscriptions_info_by_topic(self.topic)}
        if nodes:
            present = {name for name, _ in subscribers}
            return [n for n in nodes if n not in present]
        namespace = self.node.get_namespace()
        status_topic = topics.CONTROLLER_STATUS.qualified(namespace)
        controllers = {(info.node_name, info.node_namespace)
                       for info in self.node.get_publishers_info_by_topic(status_topic)}
        missing = [] if subscribers & controllers else ['the controller (publisher of '
                                                        f'{status_topic})']
        recorders = [(name, ns) for name, ns in self.node.get_node_names_and_namespaces()
                     if name == 'recorder' and ns == namespace]
        missing += [names.qualify(name, ns) for name, ns in recorders if (name, ns) not in subscribers]
        if not missing and self.publisher.get_subscription_count() < len(subscribers & controllers) + len(recorders):
            missing.append('DDS matching of the subscribers')
        return missing

    def wait_for_subscribers(self, nodes: list[str], timeout: float) -> list[str]:
        """Wait until cmd_vel has the subscribers missing_subscribers() names; return the missing."""
        deadline = time.monotonic() + timeout
        while True:
            missing = self.missing_subscribers(nodes)
            if not missing or time.monotonic() > deadline or self.stop.is_set():
                return missing
            self.spin_for(0.05)

    def wait_for_active_driver(self, timeout: float) -> bool:
        """True once the driver's latest supply_state says active (a late joiner gets older
        states first); False after `timeout` s or on a stop request."""
        deadline = time.monotonic() + timeout
        while self.verdict.ready_problem():
            if time.monotonic() > deadline or self.stop.is_set():
                return False
            self.spin_for(0.05)
        return True

    def send(self, velocity: float, next_ns: int | None = None) -> None:
        """Publish `velocity`; in lockstep for the instant next_send_ns, the next one coming
        at `next_ns`."""
        message = self._twist()
        message.linear.x = float(velocity)
        self.publisher.publish(message)
        if self.in_lockstep:
            at = self.next_send_ns
            self.next_send_ns = next_ns if next_ns is not None else at + 1
            self.lockstep.sent(self.topic, at, self.next_send_ns)

    def stop_and_wait(self, timeout: float = DELIVERY_TIMEOUT_S) -> bool:
        """Send 0 m/s; True once every matched subscriber acknowledged it within `timeout` s
        (a recorder then holds the final stop); in lockstep, once every participant is done
        past it."""
        self.send(0.0)
        if self.in_lockstep:
            return self.lockstep.leave(timeout)
        return wait_for_acknowledgement(self.publisher, timeout)


def _run_driver(drive, sim_time: bool, namespace: str, out) -> int:
    """Run `drive(driver) -> exit code` with a `capsubot_drive` node; send 0 m/s at the end
    and say when it was not acknowledged (run_node: the handlers from before are restored,
    `capsubot demo` drives inside its own process)."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    def create(start):
        return Node('capsubot_drive', namespace=namespace,
                    parameter_overrides=[Parameter('use_sim_time', value=sim_time)])

    drivers = []

    def spin(node, executor, stop) -> int:
        drivers.append(CmdVelPublisher(node, executor, stop))
        code = drive(drivers[0])
        return INTERRUPTED_EXIT if stop.is_set() and code == 0 else code

    def finish(node, code: int) -> int:
        if not drivers:
            return code
        return _exit_code(code, drivers[0].stop_and_wait(), out, drivers[0].topic)

    return run_node('capsubot drive', create, spin=spin, finish=finish, restore_signals=True)


def drive_profile(stretches: list[Stretch], sim_time: bool, rate: float, out=sys.stdout,
                  wait_for: list[str] | None = None, wait_timeout: float = 30.0,
                  namespace: str = names.ROOT) -> int:
    """Publish the profile's velocities at `rate` Hz; return an exit code (1 when the driver
    latched, was deactivated or rejected a command meanwhile, naming the stretch lost).

    The profile starts once the controller and a running recorder subscribe to cmd_vel
    (CmdVelPublisher.missing_subscribers), or one from each node in `wait_for`.
    """
    def drive(driver: CmdVelPublisher) -> int:
        if not driver.wait_for_clock(timeout=wait_timeout):
            out.write(f'drive: no /clock after {wait_timeout:.0f} s; is the simulator running '
                      'with --sim-time?\n')
            return 1
        missing = driver.wait_for_subscribers(list(wait_for or []), timeout=wait_timeout)
        if missing and not driver.stop.is_set():
            out.write(f'drive: {driver.topic} has no subscription from {", ".join(missing)} after '
                      f'{wait_timeout:.0f} s\n')
            return 1
        namespace = driver.node.get_namespace()
        state_topic = topics.SUPPLY_STATE.qualified(namespace)
        if not driver.node.count_publishers(state_topic):
            out.write(f'drive: no driver_node publishes {state_topic}: its verdict is not followed\n')
        elif not driver.wait_for_active_driver(wait_timeout):
            out.write(f'drive: {driver.verdict.ready_problem()}: nothing driven; re-arm it with '
                      f'`{rearm_command(namespace)}`\n')
            return 1
        if driver.in_lockstep:
            return _drive_in_lockstep(driver, stretches, rate, namespace, out)
        start = driver.now()
        total = profile_duration(stretches)
        current = None
        while not driver.stop.is_set():
            if driver.lost_suite():
                out.write(f'drive: {driver.lost}; stopping\n')
                return 1
            elapsed = driver.now() - start
            number = stretch_at(stretches, elapsed)
            if number is None:
                out.write('drive: profile done, sending 0 m/s\n')
                break
            velocity = stretches[number].velocity
            if number != current:
                current = _begin_stretch(driver, stretches, number, elapsed, total, out)
            if driver.verdict.loss is not None:
                _report_loss(driver, stretches, number, namespace, out)
                return 1
            driver.send(velocity)
            _sleep_on_clock(driver, 1.0 / rate)
        return 0
    return _run_driver(drive, sim_time, namespace, out)


def _drive_in_lockstep(driver: CmdVelPublisher, stretches: list[Stretch], rate: float,
                       namespace: str, out) -> int:
    """The profile at exact instants of simulated time, one every 1/rate s from the next
    whole interval on; each sent once simulated time has reached the one before. Follows
    the driver's verdict and the clock owner as the wall-clock loop does."""
    interval = max(1, round(1e9 / rate))
    start = driver.next_send_ns = driver.lockstep.begin(interval)
    total = profile_duration(stretches)
    current = None
    out.write(f'drive: lockstep simulated time, starting at {start * 1e-9:.3f} s\n')
    while not driver.stop.is_set():
        at = driver.next_send_ns
        elapsed = (at - start) * 1e-9
        number = stretch_at(stretches, elapsed)
        if number is None:
            out.write('drive: profile done, sending 0 m/s\n')
            break
        if not _wait_in_lockstep(driver, at - interval):
            if driver.lost:
                out.write(f'drive: {driver.lost}; stopping\n')
                return 1
            break
        velocity = stretches[number].velocity
        if number != current:
            current = _begin_stretch(driver, stretches, number, elapsed, total, out)
        if driver.verdict.loss is not None:
            _report_loss(driver, stretches, number, namespace, out)
            return 1
        driver.send(velocity, at + interval)
    return 0


def _begin_stretch(driver: CmdVelPublisher, stretches: list[Stretch], number: int, elapsed: float,
                   total: float, out) -> int:
    """Say that stretch `number` begins at `elapsed` s of `total`, and follow the driver's verdict
    for it; returns `number`."""
    out.write(f'drive: t = {elapsed:6.2f} s of {total:.2f} s: {stretches[number].velocity:+.4f} m/s\n')
    out.flush()
    if driver.verdict.latest is not None:
        driver.verdict.begin(stretch_label(stretches, number))
    return number


def _wait_in_lockstep(driver: CmdVelPublisher, t_ns: int) -> bool:
    """Serve the node until simulated time reaches t_ns; False when stopped, out of lockstep
    or the suite is gone (driver.lost says why) first."""
    lockstep = driver.lockstep
    while not driver.stop.is_set() and lockstep.active and lockstep.now_ns() < t_ns:
        if driver.lost_suite():
            return False
        driver.spin_for(0.01)
    return lockstep.active and lockstep.now_ns() >= t_ns


def _report_loss(driver: CmdVelPublisher, stretches: list[Stretch], number: int, namespace: str,
                 out) -> None:
    """Say which stretch the driver's verdict ended and which were not run."""
    out.write(f'drive: {driver.verdict.loss.text(namespace)}\n')
    if number + 1 < len(stretches):
        out.write(f'drive: not run: stretches {number + 2}-{len(stretches)} of the profile\n'
                  if number + 2 < len(stretches) else
                  f'drive: not run: stretch {len(stretches)} of the profile\n')


def _exit_code(code: int, delivered: bool, out, topic: str = '/cmd_vel') -> int:
    """`code`; says so when the final 0 m/s was not acknowledged by every subscriber.

    A warning, not a failure: a subscriber that cannot acknowledge is often a process that
    died (DDS keeps it matched until its lease ends, 20 s by default), and the controller,
    which is what stops the robot, stops by itself after its command_timeout.
    """
    if not delivered:
        out.write(f'drive: warning: the final 0 m/s was not acknowledged by every {topic} '
                  f'subscriber within {DELIVERY_TIMEOUT_S:g} s (a subscriber that died stays '
                  'matched until its DDS lease ends; a recorder may lack the stop)\n')
    return code


def _sleep_on_clock(driver: CmdVelPublisher, seconds: float) -> None:
    """Wait `seconds` on the node's clock (wall or simulated)."""
    target = driver.now() + seconds
    wall_deadline = time.monotonic() + max(seconds, 0.01) * 50
    while (driver.now() < target and time.monotonic() < wall_deadline
           and not driver.stop.is_set() and not driver.lost_suite()):
        driver.spin_for(min(seconds, 0.01))


def drive_keys(step: float, rate: float, sim_time: bool, out=sys.stdout,
               namespace: str = names.ROOT) -> int:
    """Interactive driving: keys change the velocity by `step` m/s."""
    if not sys.stdin.isatty():
        out.write('drive --keys needs a terminal; use --profile in scripts\n')
        return 2

    def drive(driver: CmdVelPublisher) -> int:
        velocity = 0.0
        settings = termios.tcgetattr(sys.stdin)
        out.write(KEY_HELP + '\n')
        interval = max(1, round(1e9 / rate))
        if driver.wait_for_clock(timeout=30.0) and driver.in_lockstep:  # keys at simulated instants
            driver.next_send_ns = driver.lockstep.begin(interval)
        try:
            tty.setcbreak(sys.stdin.fileno())
            while not driver.stop.is_set():
                ready, _, _ = select.select([sys.stdin], [], [], 1.0 / rate)
                if ready:
                    key = sys.stdin.read(1)
                    if key == '\x1b':
                        key = {'[A': 'w', '[B': 's'}.get(sys.stdin.read(2), '')
                    if key == 'q':
                        break
                    if key in ('w', 's'):
                        velocity += step if key == 'w' else -step
                    elif key in (' ', '0'):
                        velocity = 0.0
                    out.write(f'\rcommand {velocity:+.4f} m/s   ')
                    out.flush()
                if driver.in_lockstep:
                    driver.lockstep.wait_until(driver.next_send_ns - interval)
                    driver.send(velocity, driver.next_send_ns + interval)
                else:
                    driver.send(velocity)
                driver.spin_for(0.0)
        finally:
            termios.tcsetattr(sys.stdin, termios.TCSADRAIN, settings)
            out.write('\n')
        return 0
    return _run_driver(drive, sim_time, namespace, out)
