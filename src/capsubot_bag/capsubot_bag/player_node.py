"""The `player` node: replays a rosbag2 MCAP bag (or a bare .mcap file), as `ros2 bag play`.

Messages are published as recorded (CDR bytes, no deserialisation) with their
recorded types, at the recorded intervals divided by `playback_rate`, from `start_offset`
seconds after the first message, for the chosen `topics` (all if empty), once or
in a `loop`. Each topic's publisher gets a QoS the recorded publishers offered
(reliable unless all were best effort, transient local if all were).

With `clock` true the node publishes /clock (rosgraph_msgs/Clock, best effort)
at `clock_frequency` with the bag time being replayed, as `ros2 bag play --clock`
does, so nodes with use_sim_time follow the recording; a recorded /clock topic
is then not replayed.

Services: ~/pause and ~/resume (std_srvs/Trigger) freeze and continue replay
(bag time, hence /clock, stands still meanwhile). The node exits when replay
ends (not looping) and every reliable subscriber has acknowledged the last
message (at most 2 s, a warning names the topics otherwise), on
SIGINT/SIGTERM/SIGHUP, or with exit code 1 on bad parameters.

Safety: a recording holds the commands that drove the robot and what the
driver published about the supply. Replayed into a live suite they would
drive it again (or fake the driver's reports), so by default the player never
publishes the command topics (/cmd_vel, /capsubot/pwm) nor the driver-owned
ones (/capsubot/schedule, /capsubot/supply_state, /diagnostics,
/driver_node/...): `replay_commands` true replays them too. It is refused
while the graph has a node, whatever its name and namespace, that subscribes
to a command topic (NS/cmd_vel, NS/capsubot/pwm: a driver, a controller, a
recorder) or publishes a driver topic (NS/capsubot/schedule,
NS/capsubot/supply_state: a driver); the graph is watched before the first
message for DISCOVERY_S and until it has not changed for DISCOVERY_S (a busy
machine discovers nodes late), every GUARD_PERIOD_S while replaying, and before
any command message once a new subscriber has matched its topic; replay stops
(exit 1) when such a node appears.

Parameters: player_parameters.py, read at start; capsubot_common.node_main runs the node.
"""
from __future__ import annotations

import collections
import sys
import threading
import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from capsubot_common import names, ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node, spin_until_stopped
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change, read_at_start

from . import playback, recording, rosbag2
from .player_parameters import PARAMETERS
from .ros_interop import message_class, qos_from_dict

CLOCK_TOPIC = names.CLOCK
# Relative: a recording made in a namespace (/a/cmd_vel) is protected as one made in the root.
COMMAND_TOPICS = (names.CMD_VEL, names.PWM)
DRIVER_TOPICS = (names.SCHEDULE, names.SUPPLY_STATE)
DRIVER_NODE = names.DRIVER_NODE
DISCOVERY_S = 3.0
"""Seconds the player looks at the graph before replaying commands, and that the graph must
have stayed unchanged (discovery takes time, more on a busy machine)."""
DISCOVERY_LIMIT_S = 30.0
"""Longest look at a graph that keeps changing before replaying commands."""
GUARD_PERIOD_S = 0.1
"""Seconds between looks at the graph while the commands are replayed."""
NAMING_S = 2.0
"""Seconds a refusal waits for the names of the nodes it found (DDS discovers a node's
endpoints before its name)."""
UNNAMED = '_NODE_NAME_UNKNOWN_'  # rclpy's node name of an endpoint whose node is not known yet
DELIVERY_TIMEOUT_S = 2.0
"""Longest wait (s) after the last message for every matched reliable subscriber to
acknowledge all that was replayed (a subscriber that died never does)."""
LINGER_S = 0.3
"""Seconds the node then stays up: best-effort samples have no acknowledgement to wait
for, and the writer may still be sending the last ones."""


def protected(topic: str) -> bool:
    """A topic that drives the robot or belongs to the driver (see the module docstring)."""
    return (any(names.is_relative_name(topic, name) for name in COMMAND_TOPICS + DRIVER_TOPICS)
            or topic == names.DIAGNOSTICS or f'/{DRIVER_NODE}/' in topic + '/')


def is_command_topic(topic: str) -> bool:
    """/cmd_vel or /capsubot/pwm, in any namespace."""
    return any(names.is_relative_name(topic, name) for name in COMMAND_TOPICS)


def live_users(node: Node) -> list[str]:
    """What on the graph replayed commands would reach, or replayed driver topics be mixed
    into: every other node subscribing to a command topic or publishing a driver topic, in
    any namespace ('NODE subscribes to TOPIC', 'NODE publishes TOPIC')."""
    own = node.get_fully_qualified_name()
    found = []
    for topic, _ in node.get_topic_names_and_types():
        if is_command_topic(topic):
            found += [f'{who} subscribes to {topic}' for who in
                      _node_names(node.get_subscriptions_info_by_topic(topic)) if who != own]
        if any(names.is_relative_name(topic, name) for name in DRIVER_TOPICS):
            found += [f'{who} publishes {topic}' for who in
                      _node_names(node.get_publishers_info_by_topic(topic)) if who != own]
    return found


def _node_names(endpoints) -> list[str]:
    return sorted({'a node not named yet' if e.node_name == UNNAMED else
                   names.qualify(e.node_name, e.node_namespace) for e in endpoints})


class Player(Node):
    """Publishes the messages of a bag on a thread timed by a PlaybackClock."""

    def __init__(self, argv: list[str], parameter_overrides: list[Parameter] = ()):
        super().__init__('player', parameter_overrides=list(parameter_overrides))
        value = declare_parameters(self, PARAMETERS, argv=argv, overrides=parameter_overrides)
        on_parameter_change(self, PARAMETERS, read_at_start(
            PARAMETERS, 'use ~/pause and ~/resume, or restart the player'))
        if not value['bag']:
            raise ValueError('parameter bag is empty: give a bag directory or an .mcap file')
        self.bag = value['bag']
        self.loop = bool(value['loop'])
        self.start_offset = float(value['start_offset'])
        self.delay = float(value['delay'])
        self.clock = playback.PlaybackClock(value['playback_rate'])
        if value['start_paused']:
            self.clock.pause()

        for warning in rosbag2.check_bag(self.bag).warnings:
            self.get_logger().warn(warning)
        recorded = {t.name: t for t in rosbag2.read_topics(self.bag)}
        wanted = [recording.normalize_topic(t) for t in (value['topics'] or []) if t.strip()]
        missing = [t for t in wanted if t not in recorded]
        if missing:
            self.get_logger().warn(f'topics not in {self.bag}: {missing}')
        names = [t for t in (wanted or recorded) if t in recorded]
        if value['clock']:
            names = [t for t in names if t != CLOCK_TOPIC]
        held_back = [t for t in names if protected(t)]
        if held_back and not value['replay_commands']:
            if wanted and any(t in held_back for t in wanted):
                raise ValueError(f'{", ".join(t for t in wanted if t in held_back)}: command or '
                                 'driver topics are replayed only with replay_commands true '
                                 '(capsubot play --with-commands)')
            names = [t for t in names if t not in held_back]
            self.get_logger().info(f'not replaying the command and driver topics {held_back} '
                                   '(replay_commands false)')
        guarded = bool(held_back and value['replay_commands'])
        if guarded:
            self._refuse_if_in_use()
        self._publishers_by_topic = {}
        for name in names:
            topic = recorded[name]
            try:
                msg_class = message_class(topic.type)
            except (ImportError, AttributeError, ValueError) as error:
                self.get_logger().warn(f'not replaying {name}: type {topic.type} is not installed ({error})')
                continue
            qos = recording.playback_qos(topic.offered_qos_profiles)
            self._publishers_by_topic[name] = self.create_publisher(msg_class, name, qos_from_dict(qos))
        self.published = collections.Counter()
        self._clock_publisher = None
        if value['clock']:
            self._clock_publisher = ros_topics.publisher(self, topics.CLOCK_TOPIC)
            self.create_timer(1.0 / value['clock_frequency'], self._publish_clock)
        # Replayed command topics, and how many subscribers each publisher had matched at the
        # last look at the graph (a new one is looked at before the next command goes out).
        self._command_topics = {t for t in self._publishers_by_topic if is_command_topic(t)} if guarded else set()
        self._matched: dict[str, int] = {}
        if guarded:
            self.create_timer(GUARD_PERIOD_S, self._guard)
        self.create_service(Trigger, '~/pause', self._on_pause)
        self.create_service(Trigger, '~/resume', self._on_resume)
        self._stop = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._play, name='player', daemon=True)
        self.get_logger().info(
            f'replaying {len(self._publishers_by_topic)} topics of {self.bag} at rate {self.clock.rate}'
            f'{" in a loop" if self.loop else ""}{", publishing /clock" if value["clock"] else ""}')
        self._thread.start()

    def _refuse_if_in_use(self) -> None:
        """ValueError when live_users() finds a node (replayed commands would reach it)."""
        start = time.monotonic()
        deadline = start + DISCOVERY_S
        graph = None
        while time.monotonic() < min(deadline, start + DISCOVERY_LIMIT_S):
            seen = sorted(self.get_node_names_and_namespaces())
            if seen != graph:
                graph, deadline = seen, max(deadline, time.monotonic() + DISCOVERY_S)
            users = live_users(self)
            if users:
                named_by = time.monotonic() + NAMING_S
                while any('not named yet' in u for u in users) and time.monotonic() < named_by:
                    time.sleep(0.05)
                    users = live_users(self) or users
                raise ValueError(f'replay_commands refused: {"; ".join(users)}: the recorded '
                                 'commands would drive a live suite (or its driver\'s reports be '
                                 'mixed with the recorded ones); stop those nodes first')
            time.sleep(0.05)

    def _new_subscriber(self, publisher) -> bool:
        """True when `publisher` has matched more subscribers than at the last call."""
        count = publisher.get_subscription_count()
        before = self._matched.get(publisher.topic_name, count)
        self._matched[publisher.topic_name] = count
        return count > before

    def _guard(self) -> None:
        """While replaying commands: stop at once when live_users() finds a node."""
        if self.done.is_set():
            return
        users = live_users(self)
        if users:
            self.error = RuntimeError(f'replay_commands: {"; ".join(users)} appeared during '
                                      'replay; replay stopped')
            self.get_logger().error(str(self.error))
            self._stop.set()

    def _play(self) -> None:
        try:
            if self.delay and self._stop.wait(self.delay):
                return
            topics = list(self._publishers_by_topic)
            while not self._stop.is_set():
                begin, messages = playback.replay_messages(self.bag, topics, self.start_offset)
                if begin is None:
                    self.get_logger().warn(f'{self.bag} has no message to replay')
                    return
                self.clock.start(begin)
                self._started.set()
                for message in messages:
                    if not self.clock.wait_until(message.log_time, self._stop):
                        return
                    publisher = self._publishers_by_topic[message.topic]
                    if message.topic in self._command_topics and self._new_subscriber(publisher):
                        self._guard()  # at once: a driver matched since the last look
                        if self._stop.is_set():
                            return
                    publisher.publish(message.data)
                    self.published[message.topic] += 1
                if not self.loop:
                    return
        except Exception as error:  # a damaged file: report it and end replay
            self.error = error
            self.get_logger().error(f'replay failed: {error!r}')
        finally:
            self.done.set()

    def _publish_clock(self) -> None:
        if not self._started.is_set() or self.done.is_set():
            return
        message = Clock()
        bag_time = self.clock.now()
        message.clock.sec, message.clock.nanosec = divmod(bag_time, 1_000_000_000)
        self._clock_publisher.publish(message)

    def _on_pause(self, _request, response):
        response.success = self.clock.pause()
        response.message = 'paused' if response.success else 'already paused'
        return response

    def _on_resume(self, _request, response):
        response.success = self.clock.resume()
        response.message = 'resumed' if response.success else 'not paused'
        return response

    def wait_for_delivery(self, timeout_s: float) -> bool:
        """Wait, at most `timeout_s` in all, until every matched reliable subscriber has
        acknowledged every replayed message; log the topics it did not happen for."""
        deadline = time.monotonic() + timeout_s
        late = [topic for topic, publisher in self._publishers_by_topic.items()
                if not wait_for_acknowledgement(publisher, max(0.0, deadline - time.monotonic()))]
        if late:
            self.get_logger().warning(f'not acknowledged by every subscriber within {timeout_s} s: '
                                      f'{", ".join(late)}')
        return not late

    def stop(self) -> None:
        """End replay and wait for the replay thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        total = sum(self.published.values())
        self.get_logger().info(f'published {total} messages: {dict(self.published)}')


def _spin(node: Player, executor, stop) -> int:
    """Replay until done or a stop request; once done, wait for the last messages to be
    acknowledged and linger for the best-effort ones; exit 1 when replay failed."""
    spin_until_stopped(node, executor, stop, done=node.done.is_set)
    if node.done.is_set() and node.error is None:
        node.wait_for_delivery(DELIVERY_TIMEOUT_S)
        deadline = time.monotonic() + LINGER_S
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    if node.error is not None:
        print(f'player: replay stopped: {node.error}', file=sys.stderr)
        return 1
    return 0


def _finish(node: Player, code: int) -> None:
    node.stop()


def run(args: list[str] | None = None, parameter_overrides: list[Parameter] | None = None) -> int:
    """Replay until done or SIGINT/SIGTERM/SIGHUP; exit code 0, 2 for refused parameters, 1
    for a damaged bag (capsubot_common.node_main)."""
    return run_node('player', lambda start: Player(start.argv, parameter_overrides or []),
                    args=args, summary=__doc__, parameters=PARAMETERS, spin=_spin,
                    finish=_finish, start_errors=(rosbag2.BagError, OSError))


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == '__main__':
    main()
