"""Runs a sweep plan on the live suite: PwmCommand on /capsubot/pwm, one point after the other.

The node (`sweep`) waits for a subscriber (the driver) and for the driver's
supply_state saying it is active, then publishes each point's command and
re-publishes it at `keepalive_rate` (Hz, node clock) so the driver's command
watchdog never stops the output, holds it for the point's dwell measured on the
node clock (simulated seconds when use_sim_time is true, so the dwell follows the
simulation however fast it runs), and ends with a stop command (amplitude 0), also
when interrupted by SIGINT/SIGTERM/SIGHUP, and exits only once every subscriber
acknowledged it (or says it did not). It follows the driver's verdict
(capsubot_driver.verdict): a rejected command, or the driver leaving its active state
(a latch, a deactivation), ends the sweep at once with exit code 1, naming the point
that was lost and those not run. Against a lockstep simulator (capsubot_common.lockstep)
it takes part in the lockstep: each command goes out stamped at an exact instant of
simulated time on the keep-alive grid, promised before, so the clock neither runs away
from the sweep nor waits for it, and the final stop counts as delivered once every
participant is done past it.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter

from capsubot_common import names, ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import LockstepCommander
from capsubot_driver.verdict import VerdictFollower, rearm_command
from capsubot_msgs.msg import PwmCommand

from .sweep import SweepPoint

PWM_TOPIC = names.PWM  # relative: the sweep node's namespace (--namespace)
DELIVERY_TIMEOUT_S = 5.0
"""Longest wait (s) for every subscriber to acknowledge the final stop before exiting."""


class SweepRunner(Node):
    """Publishes the current command of a sweep and keeps it alive."""

    def __init__(self, topic: str = PWM_TOPIC, keepalive_rate: float = 10.0, **kwargs):
        super().__init__('sweep', **kwargs)
        if not keepalive_rate > 0.0:
            raise ValueError(f'keepalive rate {keepalive_rate} Hz must be > 0')
        self.publisher = ros_topics.publisher(self, topics.PWM, name=topic)
        self.current: SweepPoint | None = None
        self.step = ''
        self.published = 0
        self.verdict = VerdictFollower()
        ros_topics.subscription(self, topics.SUPPLY_STATE, self.verdict.observe)
        self.keepalive_period = 1.0 / keepalive_rate
        self.keepalive_timer = self.create_timer(self.keepalive_period, self._keep_alive)

    def command(self, point: SweepPoint, step: str) -> None:
        """Publish `point` (the sweep's `step`) now and keep re-publishing it."""
        self.current, self.step = point, step
        self.send(point)

    def stop(self) -> None:
        """Publish a stop (amplitude 0, at the last period and duty) once; end the keep-alive."""
        last = self.current or SweepPoint(0.1, 0.5, 0.0, 0.0)
        self.current = None
        self.send(dataclasses.replace(last, amplitude=0.0))

    def _keep_alive(self) -> None:
        if self.current is not None:
            self.send(self.current)

    def send(self, point: SweepPoint, stamp_ns: int | None = None) -> None:
        """Publish `point`'s command once, stamped now on the node clock or at `stamp_ns`."""
        message = PwmCommand()
        if stamp_ns is None:
            message.header.stamp = self.get_clock().now().to_msg()
        else:
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        message.period, message.duty, message.amplitude = point.period, point.duty, point.amplitude
        self.publisher.publish(message)
        if point.amplitude > 0.0:  # a stop's verdict is no step of the experiment
            self.verdict.sent(message.header.stamp, self.step)
        self.published += 1

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9


def run_sweep(points: Sequence[SweepPoint], *, topic: str = PWM_TOPIC, keepalive_rate: float = 10.0,
              sim_time: bool = False, wait_for_subscriber_s: float = 10.0,
              report: Callable[[str], None] = print, namespace: str = names.ROOT) -> int:
    """Run the plan; exit code 0 when done, 1 without a subscriber or an active driver or when a
    point was lost (the driver rejected it or left its active state), 130 when interrupted
    (SIGINT/SIGTERM/SIGHUP; capsubot_common.node_main, the handlers from before restored)."""
    def create(start) -> SweepRunner:
        return SweepRunner(topic, keepalive_rate, namespace=namespace,
                           parameter_overrides=[Parameter('use_sim_time', value=bool(sim_time))])

    def sweep(node: SweepRunner, executor, stop) -> int:
        return _sweep(node, executor, stop, points, sim_time, wait_for_subscriber_s, report)

    return run_node('capsubot sweep', create, args=[], spin=sweep, restore_signals=True)


def point_label(number: int, total: int, point: SweepPoint) -> str:
    return f'point {number}/{total} (T {point.period:.6g} s, tau {point.duty:.6g}, U {point.amplitude:.6g} V)'


def _wait_for_driver(node: SweepRunner, executor, stop, timeout_s: float, report) -> int:
    """0 once the driver listens and says it is active (a late joiner gets the states before the
    latest too, oldest first); else the exit code, said why."""
    topic = node.publisher.topic_name  # fully qualified, for the reports
    state_topic = topics.SUPPLY_STATE.qualified(node.get_namespace())
    deadline = time.monotonic() + timeout_s
    while node.publisher.get_subscription_count() == 0 or node.verdict.ready_problem():
        if stop.is_set():
            return 130
        if time.monotonic() > deadline:
            if node.publisher.get_subscription_count() == 0:
                report(f'no subscriber on {topic} after {timeout_s:.0f} s: is the driver running?')
            elif node.verdict.latest is None:
                report(f'no {state_topic} from driver_node after {timeout_s:.0f} s: is the driver running?')
            else:
                report(f'{node.verdict.ready_problem()}: nothing swept; re-arm it with '
                       f'`{rearm_command(node.get_namespace())}`')
            return 1
        executor.spin_once(timeout_sec=0.05)
    return 0


def _sweep(node: SweepRunner, executor, stop, points: Sequence[SweepPoint], sim_time: bool,
           wait_for_subscriber_s: float, report: Callable[[str], None]) -> int:
    topic = node.publisher.topic_name  # fully qualified, for the reports
    code = _wait_for_driver(node, executor, stop, wait_for_subscriber_s, report)
    if code:
        return code
    lockstep = (LockstepCommander(node, (topic,), lambda seconds: executor.spin_once(timeout_sec=seconds),
                                  stop) if sim_time else None)
    if lockstep is not None:
        deadline = time.monotonic() + wait_for_subscriber_s
        while (node.now_s() == 0.0 or lockstep.owner_on_graph()) and not lockstep.active \
                and not stop.is_set():
            if time.monotonic() > deadline:
                report('no /clock received: is the simulation running with publish_clock?')
                return 1
            executor.spin_once(timeout_sec=0.05)
        if lockstep.active:
            return _sweep_in_lockstep(node, lockstep, stop, points, report)
    lost = None
    for number, point in enumerate(points, start=1):
        step = point_label(number, len(points), point)
        report(f'{step} for {point.dwell:.6g} s')
        node.command(point, step)
        start = node.now_s()
        while node.now_s() - start < point.dwell:
            if stop.is_set():
                code = 130
                break
            if node.verdict.loss is not None:
                lost = number
                break
            executor.spin_once(timeout_sec=0.02)
        if code or lost:
            break
    node.stop()
    delivered = wait_for_acknowledgement(node.publisher, DELIVERY_TIMEOUT_S)
    if lost:
        _report_loss(node, lost, len(points), report)
        code = 1
    if not delivered:
        report(f'the final stop (amplitude 0) was not acknowledged by every subscriber of '
               f'{topic} within {DELIVERY_TIMEOUT_S:g} s: check the driver')
        return code or 1
    report('stopped (amplitude 0)' if not code else
           'interrupted: stopped (amplitude 0)' if code == 130 else 'stopped (amplitude 0) after the loss')
    return code


def _report_loss(node: SweepRunner, lost: int, total: int, report: Callable[[str], None]) -> None:
    """Say which point the driver's verdict ended and which were not run."""
    report(node.verdict.loss.text(node.get_namespace()))
    if lost < total:
        report(f'not run: points {lost + 1}-{total}' if lost + 1 < total else f'not run: point {total}')


def _sweep_in_lockstep(node: SweepRunner, lockstep: LockstepCommander, stop,
                       points: Sequence[SweepPoint], report: Callable[[str], None]) -> int:
    """The plan at exact instants of simulated time: each point from the instant the last one
    ended, re-sent every keep-alive interval, each command sent once simulated time has
    reached the one before; the stop at the end (or when interrupted, or when the driver's
    verdict lost a point)."""
    topic = node.publisher.topic_name
    interval = max(1, round(1e9 * node.keepalive_period))
    node.keepalive_timer.cancel()  # every command goes out at its instant, from here
    at = lockstep.begin(interval)
    code, lost = 0, None
    for number, point in enumerate(points, start=1):
        node.step = point_label(number, len(points), point)
        report(f'{node.step} for {point.dwell:.6g} s (lockstep, from {at * 1e-9:.3f} s)')
        end = at + round(point.dwell * 1e9)
        while at < end:
            if not lockstep.wait_until(at - interval):
                code = 130
                break
            if node.verdict.loss is not None:
                lost = number
                break
            node.send(point, at)
            lockstep.sent(topic, at, at + interval)
            at += interval
        if code or lost:
            break
    node.current = None
    node.send(dataclasses.replace(points[-1] if points else SweepPoint(0.1, 0.5, 0.0, 0.0),
                                  amplitude=0.0), at)
    lockstep.sent(topic, at, at + interval)
    delivered = lockstep.leave(DELIVERY_TIMEOUT_S)
    if lost:
        _report_loss(node, lost, len(points), report)
        code = 1
    if not delivered:
        report(f'the final stop (amplitude 0) was not taken by every lockstep participant within '
               f'{DELIVERY_TIMEOUT_S:g} s: check the driver')
        return code or 1
    report('stopped (amplitude 0)' if not code else
           'interrupted: stopped (amplitude 0)' if code == 130 else 'stopped (amplitude 0) after the loss')
    return code
