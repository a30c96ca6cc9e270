"""The test process as a lockstep participant (capsubot_common.lockstep), so that an end-to-end
test runs against simulated time it controls and no wall-clock margin decides a result.

`LockstepPeer` takes its inputs counted (the simulator then never runs further ahead of the
test than the others, and nothing the test reads is lost), publishes /cmd_vel at exact
instants of simulated time from a timeline the test writes, and can hold the clock at an
instant (`hold`) while the test does something that takes wall time (a parameter call):
what the test does while holding takes effect at that instant, on every machine.
The simulator must wait for it from the start: add `peer_name` to its
`lockstep_participants`. Everything here runs in the TestClient's executor thread.
"""
from __future__ import annotations

import bisect
import threading
import time

from capsubot_common import ros_topics, topics
from capsubot_common.lockstep import NS_PER_S
from capsubot_common.ros_lockstep import LockstepLink

COMMAND_INTERVAL_NS = 50_000_000  # /cmd_vel every 50 ms of simulated time, as capsubot drive at 20 Hz


def seconds(t_ns: int) -> float:
    return t_ns / NS_PER_S


def nanoseconds(t_s: float) -> int:
    return round(t_s * NS_PER_S)


class LockstepPeer:
    """The test client's node in lockstep: counted inputs, a /cmd_vel timeline, holds.

    inputs: {topic: (message type, QoS profile of capsubot_common.topics)} the test's progress
    waits for (the simulator's state, the driver's schedule: the test acts on a schedule
    from its start, so it may run the driver's lookahead ahead of it); collected: the same
    for topics it only keeps (the controller's status: it waits for the test's commands, so
    waiting for it would close a loop without lookahead). Messages are kept in
    `messages[topic]` in arrival order (each topic has one writer, so in its order).
    """

    def __init__(self, client, inputs: dict, collected: dict | None = None,
                 command_topic: str | None = '/cmd_vel'):
        from geometry_msgs.msg import Twist
        self.client = client
        self.node = client.node
        self.name = self.node.get_fully_qualified_name()
        self.lock = threading.Lock()
        collected = collected or {}
        self.messages: dict[str, list] = {topic: [] for topic in (*inputs, *collected)}
        self._changes: list[int] = []   # instants (ns) the commanded velocity changes
        self._velocities: list[float] = []
        self._hold_ns: int | None = None
        self._next_send_ns: int | None = None
        self._twist = Twist
        self.command_publisher = (ros_topics.publisher(self.node, topics.CMD_VEL, command_topic)
                                  if command_topic else None)
        outputs = (self.command_publisher.topic_name,) if self.command_publisher else ()
        self.link = LockstepLink(self.node, inputs=tuple(inputs), outputs=outputs,
                                 after_lookahead=True, act=self._act)
        for topic, (message_type, profile) in (*inputs.items(), *collected.items()):
            self.node.create_subscription(message_type, topic, self._taker(topic, topic in inputs),
                                          ros_topics.qos_profile(profile))

    def _taker(self, topic: str, counted: bool):
        def take(message, info) -> None:
            with self.lock:
                self.messages[topic].append(message)
            if counted:
                self.link.taken(topic, info)
                self.link.advance()
        return take

    # -- what the test asks ----------------------------------------------------
    def command(self, velocity: float, at_s: float | None = None) -> float:
        """Command `velocity` (m/s) from simulated time at_s on (default: the next instant
        not promised yet); returns that instant (s)."""
        with self.lock:
            at = self._first_free_ns() if at_s is None else nanoseconds(at_s)
            if self._changes and at < self._changes[-1]:
                raise ValueError(f'commands go forward in time: {at_s} s is before the last one')
            self._changes.append(at)
            self._velocities.append(float(velocity))
        self._poke()
        return seconds(at)

    def hold(self, at_s: float) -> None:
        """Promise nothing from at_s on: the clock stops within the lookahead after it."""
        with self.lock:
            self._hold_ns = nanoseconds(at_s)

    def release(self) -> None:
        with self.lock:
            self._hold_ns = None
        self._poke()

    def now(self) -> float:
        """Simulated time (s) up to which the test has taken every input."""
        done = self.link.reported_ns
        return -1.0 if done is None else seconds(done)

    def clock(self) -> float:
        """The simulator's progress (s), -1 before its first."""
        book = self.link.book
        if not book.active:
            return -1.0
        return seconds(book.participants[book.clock_owner].done_until_ns)

    def wait_until(self, t_s: float, timeout: float, what: str = '') -> None:
        """Until the test has taken every input up to simulated time t_s."""
        deadline = time.monotonic() + timeout
        while self.now() < t_s:
            if time.monotonic() > deadline:
                raise TimeoutError(f'simulated time {t_s:.3f} s not reached in {timeout:.0f} s '
                                   f'({what or "inputs"}; the test is at {self.now():.3f} s, the '
                                   f'clock at {self.clock():.3f} s)')
            time.sleep(0.01)

    def held(self, timeout: float) -> float:
        """Wait until the clock stands at the hold (the test is done up to just before it);
        the simulated time (s) it stands at."""
        deadline = time.monotonic() + timeout
        while self._hold_ns is None or self.link.reported_ns != self._hold_ns - 1:
            if time.monotonic() > deadline:
                raise TimeoutError(f'the clock did not reach the hold ({self.now():.3f} s)')
            time.sleep(0.01)
        return seconds(self._hold_ns)

    # -- the participant ------------------------------------------------------------
    def _first_free_ns(self) -> int:
        """The first command instant after what was promised (on the 50 ms grid)."""
        done = self.link.reported_ns if self.link.reported_ns is not None else -1
        return (max(done, self._next_send_ns or -1) // COMMAND_INTERVAL_NS + 1) * COMMAND_INTERVAL_NS

    def _velocity_at(self, t_ns: int) -> float | None:
        index = bisect.bisect_right(self._changes, t_ns) - 1
        return self._velocities[index] if index >= 0 else None

    def _poke(self) -> None:
        """Act again now (from the test's thread: through the executor)."""
        self.node.executor.create_task(self.link.advance)
        self.node.executor.wake()

    def _act(self, horizon_ns: int) -> int:
        """Send the commands its inputs' horizon reaches, each just after a progress that
        ends at the instant before it (so the controller takes it at its instant); then how
        far the test is done: the horizon, but never its next command or its hold."""
        with self.lock:
            if self._next_send_ns is None:
                self._next_send_ns = (horizon_ns // COMMAND_INTERVAL_NS + 1) * COMMAND_INTERVAL_NS
            hold = self._hold_ns
            while self._next_send_ns - 1 <= horizon_ns and (hold is None or self._next_send_ns < hold):
                velocity = self._velocity_at(self._next_send_ns)
                if velocity is not None and self.command_publisher is not None:
                    self.link.report(self._next_send_ns - 1)
                    message = self._twist()
                    message.linear.x = velocity
                    self.command_publisher.publish(message)
                    self.link.count(self.command_publisher.topic_name)
                self._next_send_ns += COMMAND_INTERVAL_NS
            done = min(horizon_ns, self._next_send_ns - 1)
            if hold is not None:
                done = min(done, hold - 1)
        return done
