"""The `player` node: replays a rosbag2 MCAP bag (or a bare .mcap file), as `ros2 bag play`.

Messages are published as recorded (CDR bytes, no deserialisation) with their
recorded types, at the recorded intervals divided by `rate`, from `start_offset`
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
/driver_node/...): `replay_commands` true replays them too, and is refused
while a driver_node runs (it is looked for on the graph first).
"""
from __future__ import annotations

import collections
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from capsubot_common import names
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_args import check_node_parameters, exit_if_help
from capsubot_common.signals import limited_teardown
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from . import playback, recording, rosbag2
from .ros_interop import StopSignals, message_class, parameter_value, qos_from_dict, spin_until_stopped

CLOCK_TOPIC = names.CLOCK
# Relative: a recording made in a namespace (/a/cmd_vel) is protected as one made in the root.
COMMAND_TOPICS = (names.CMD_VEL, names.PWM)
DRIVER_TOPICS = (names.SCHEDULE, names.SUPPLY_STATE)
DRIVER_NODE = names.DRIVER_NODE
DISCOVERY_S = 3.0
"""Seconds the player looks for a running driver_node before replaying commands."""
DELIVERY_TIMEOUT_S = 2.0
"""Longest wait (s) after the last message for every matched reliable subscriber to
acknowledge all that was replayed (a subscriber that died never does)."""
LINGER_S = 0.3
"""Seconds the node then stays up: best-effort samples have no acknowledgement to wait
for, and the writer may still be sending the last ones."""

PARAMETERS = {
    'bag': ('', 'Bag directory or .mcap file to replay.'),
    'rate': (1.0, 'Replay speed factor: recorded intervals are divided by it.'),
    'loop': (False, 'Start again from the beginning (and start_offset) after the last message.'),
    'topics': ([], 'Topics to replay (empty list: all).'),
    'start_offset': (0.0, 'Seconds after the first message of the bag to start replay at.'),
    'clock': (False, 'Publish /clock with the bag time being replayed.'),
    'clock_frequency': (100.0, 'Hz at which /clock is published when clock is true.'),
    'start_paused': (False, 'Start paused; call ~/resume to begin.'),
    'delay': (0.0, 'Seconds to wait after creating the publishers before replay, '
                   'so that subscribers can be discovered.'),
    'replay_commands': (False, 'Also replay the command topics (/cmd_vel, /capsubot/pwm) and the '
                               "driver's (/capsubot/schedule, /capsubot/supply_state, "
                               '/diagnostics, /driver_node/...); refused while a driver_node runs.'),
}


def protected(topic: str) -> bool:
    """A topic that drives the robot or belongs to the driver (see the module docstring)."""
    return (any(names.is_relative_name(topic, name) for name in COMMAND_TOPICS + DRIVER_TOPICS)
            or topic == names.DIAGNOSTICS or f'/{DRIVER_NODE}/' in topic + '/')
_RANGES = {
    'rate': FloatingPointRange(from_value=1e-3, to_value=1e3),
    'start_offset': FloatingPointRange(from_value=0.0, to_value=1e9),
    'clock_frequency': FloatingPointRange(from_value=0.1, to_value=1e4),
    'delay': FloatingPointRange(from_value=0.0, to_value=3600.0),
}


class Player(Node):
    """Publishes the messages of a bag on a thread timed by a PlaybackClock."""

    def __init__(self, **kwargs):
        super().__init__('player', **kwargs)
        for name, (default, description) in PARAMETERS.items():
            descriptor = ParameterDescriptor(description=description)
            if name in _RANGES:
                descriptor.floating_point_range = [_RANGES[name]]
            # A list parameter is declared by type (an empty default would be typed byte[]).
            self.declare_parameter(name, Parameter.Type.STRING_ARRAY if isinstance(default, list)
                                   else default, descriptor)
        check_node_parameters(self)  # a misspelt parameter or a file without our section
        self.add_on_set_parameters_callback(self._reject_changes)
        value = {name: parameter_value(self, name, default)
                 for name, (default, _) in PARAMETERS.items()}
        if not value['bag']:
            raise ValueError('parameter bag is empty: give a bag directory or an .mcap file')
        self.bag = value['bag']
        self.loop = bool(value['loop'])
        self.start_offset = float(value['start_offset'])
        self.delay = float(value['delay'])
        self.clock = playback.PlaybackClock(value['rate'])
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
        if held_back and value['replay_commands']:
            self._refuse_if_a_driver_runs()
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
            self._clock_publisher = self.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            self.create_timer(1.0 / value['clock_frequency'], self._publish_clock)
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

    def _refuse_if_a_driver_runs(self) -> None:
        """ValueError when a driver_node is on the graph (replayed commands would reach it)."""
        deadline = time.monotonic() + DISCOVERY_S
        while time.monotonic() < deadline:
            if DRIVER_NODE in self.get_node_names():
                raise ValueError(f'replay_commands refused: {DRIVER_NODE} is running, the '
                                 'recorded commands would drive its output; stop it first')
            time.sleep(0.05)

    def _reject_changes(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in PARAMETERS:
                return SetParametersResult(
                    successful=False, reason=f'{parameter.name} is read at start; use ~/pause and '
                                             '~/resume, or restart the player')
        return SetParametersResult(successful=True)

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
                    self._publishers_by_topic[message.topic].publish(message.data)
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


def run(args: list[str] | None = None, parameter_overrides: list[Parameter] | None = None) -> int:
    """Replay until done or SIGINT/SIGTERM; exit code 0, 1 on bad parameters or a damaged bag."""
    node = None
    code = 0
    exit_if_help(sys.argv if args is None else ['player', *args], 'player', __doc__,
                 ((name, default, text) for name, (default, text) in PARAMETERS.items()))
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = Player(parameter_overrides=parameter_overrides or [])
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            spin_until_stopped(executor, node.context, stop.requested, done=node.done.is_set)
            if node.done.is_set() and node.error is None:
                node.wait_for_delivery(DELIVERY_TIMEOUT_S)
                deadline = time.monotonic() + LINGER_S
                while time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
            if node.error is not None:
                print(f'player: replay stopped: {node.error}', file=sys.stderr)
                code = 1
        except ExternalShutdownException:
            pass
        except (ValueError, rosbag2.BagError, OSError, ParameterException) as error:
            print(f'player: {error}', file=sys.stderr)
            code = 1
        finally:
            if node is not None:
                node.stop()
            with limited_teardown():
                if node is not None:
                    node.destroy_node()
                rclpy.try_shutdown()
    return code


def main(args: list[str] | None = None) -> None:
    sys.exit(run(args))


if __name__ == '__main__':
    main()
