"""`capsubot drive`: velocity commands on /cmd_vel from a profile or the keyboard.

Publishes geometry_msgs/Twist (linear.x in m/s) at a steady rate, so the
controller's command timeout never fires while driving; at the end (or on
Ctrl-C, SIGTERM, SIGHUP) it sends zero velocity and exits only once every
matched subscriber (controller, recorder) has acknowledged it, or says that one
did not. With --sim-time the profile's durations are simulated seconds (the
node follows /clock); against a lockstep simulator it takes part in the lockstep
(capsubot_common.lockstep): it sends at exact instants of simulated time and
counts as delivered once every participant is done past its final stop. With
--namespace NS it drives the robot of the suite under NS (NS/cmd_vel).
capsubot_common.node_main runs the node (exit code 130 when stopped by a signal).
"""
from __future__ import annotations

import select
import sys
import termios
import time
import tty

from capsubot_bringup.velocity_profile import Stretch, profile_duration, velocity_at
from capsubot_common import names, ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import LockstepCommander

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
        self.lockstep = (LockstepCommander(node, (self.topic,), self.spin_for, stop)
                         if self.sim_time else None)
        self.next_send_ns = 0  # lockstep: the instant the next message is for

    @property
    def in_lockstep(self) -> bool:
        return self.lockstep is not None and self.lockstep.active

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

    def wait_for_subscribers(self, nodes: list[str], timeout: float) -> list[str]:
        """Wait until cmd_vel has a subscriber (and one from each of `nodes`); return the missing."""
        deadline = time.monotonic() + timeout
        while True:
            present = {info.node_name for info in
                       self.node.get_subscriptions_info_by_topic(self.topic)}
            missing = [n for n in nodes if n not in present] if nodes else (
                [] if present else ['any subscriber'])
            if not missing or time.monotonic() > deadline or self.stop.is_set():
                return missing
            self.spin_for(0.05)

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
    """Publish the profile's velocities at `rate` Hz; return an exit code.

    The profile starts once /cmd_vel has a subscriber, or one from each node
    in `wait_for` (e.g. the controller and the recorder, so a recording holds
    the whole profile).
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
        if driver.in_lockstep:
            return _drive_in_lockstep(driver, stretches, rate, out)
        start = driver.now()
        total = profile_duration(stretches)
        current = None
        while not driver.stop.is_set():
            elapsed = driver.now() - start
            velocity = velocity_at(stretches, elapsed)
            if velocity is None:
                out.write('drive: profile done, sending 0 m/s\n')
                break
            if velocity != current:
                out.write(f'drive: t = {elapsed:6.2f} s of {total:.2f} s: {velocity:+.4f} m/s\n')
                out.flush()
                current = velocity
            driver.send(velocity)
            _sleep_on_clock(driver, 1.0 / rate)
        return 0
    return _run_driver(drive, sim_time, namespace, out)


def _drive_in_lockstep(driver: CmdVelPublisher, stretches: list[Stretch], rate: float, out) -> int:
    """The profile at exact instants of simulated time, one every 1/rate s from the next
    whole interval on; each sent once simulated time has reached the one before."""
    interval = max(1, round(1e9 / rate))
    start = driver.next_send_ns = driver.lockstep.begin(interval)
    total = profile_duration(stretches)
    current = None
    out.write(f'drive: lockstep simulated time, starting at {start * 1e-9:.3f} s\n')
    while not driver.stop.is_set():
        at = driver.next_send_ns
        velocity = velocity_at(stretches, (at - start) * 1e-9)
        if velocity is None:
            out.write('drive: profile done, sending 0 m/s\n')
            break
        if not driver.lockstep.wait_until(at - interval):
            break
        if velocity != current:
            out.write(f'drive: t = {(at - start) * 1e-9:6.2f} s of {total:.2f} s: {velocity:+.4f} m/s\n')
            out.flush()
            current = velocity
        driver.send(velocity, at + interval)
    return 0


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
    while driver.now() < target and time.monotonic() < wall_deadline and not driver.stop.is_set():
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
