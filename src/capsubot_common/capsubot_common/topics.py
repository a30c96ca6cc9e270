"""Every topic of the suite: name, message type, QoS, who publishes and who subscribes (no rclpy).

The one table the nodes create their publishers and subscriptions from
(capsubot_common.ros_topics), `capsubot up`'s plan declares to the recorder, and
docs/topics.md is generated from. Names are those of capsubot_common.names: relative ones
follow the node's namespace, the absolute ones are ROS's global topics.

QoS is a named `QosProfile` chosen on purpose; the reason is in its `reason`. A topic has
the profile its publishers offer (what the recorder declares) and the one its subscribers
ask for (`subscription`, the same unless said otherwise): a reliable subscriber may queue
less than the publisher keeps, a best-effort one takes sensor data from either kind.
"""
from __future__ import annotations

import dataclasses

from . import names
from .history import RELIABLE_HISTORY_DEPTH

RELIABILITIES = ('reliable', 'best_effort')
DURABILITIES = ('volatile', 'transient_local')


@dataclasses.dataclass(frozen=True)
class QosProfile:
    """A named QoS profile: history keep_last `depth`, reliability, durability, and why."""

    name: str
    depth: int
    reliability: str
    durability: str
    reason: str

    def __post_init__(self) -> None:
        if self.reliability not in RELIABILITIES or self.durability not in DURABILITIES:
            raise ValueError(f'QoS {self.name}: reliability {self.reliability!r} or durability '
                             f'{self.durability!r} unknown')
        if self.depth < 1:
            raise ValueError(f'QoS {self.name}: depth must be >= 1, got {self.depth}')

    @property
    def history(self) -> str:
        return 'keep_last'

    def summary(self) -> str:
        return f'{self.reliability}, {self.durability}, keep last {self.depth}'


COMMANDS = QosProfile(
    'commands', RELIABLE_HISTORY_DEPTH, 'reliable', 'volatile',
    'commands and statuses at 10-50 Hz: reliable, so a recorder gets every one; deep enough '
    'to cover 20 s of a starved reader (capsubot_common.history)')
COMMAND_QUEUE = QosProfile(
    'command_queue', 10, 'reliable', 'volatile',
    'the driver takes every PWM command in order; a driver that stalled acts on the latest '
    'ten, not on seconds of stale commands')
LATCHED = QosProfile(
    'latched', 1, 'reliable', 'transient_local',
    'a state that holds until the next one: a late joiner (`capsubot up`, `capsubot pwm`) '
    'gets the latest sample at once, and only that')
LATCHED_HISTORY = QosProfile(
    'latched_history', 100, 'reliable', 'transient_local',
    'a state that holds until the next one and that a recorder must get every one of: a '
    'sample a reader has not yet taken (its process starved of CPU, or stopped) is re-sent '
    'only while the writer keeps it, and with depth 1 the next sample evicted it (a recorder '
    'stopped for 4 s lost all 8 of the latched samples sent meanwhile at 2 Hz, none with '
    'depth 100: bench/bench_latched_history.py); a late joiner gets the latest at once, and '
    'with a subscription deeper than 1 the ones before it, in order')
SCHEDULE_QUEUE = QosProfile(
    'schedule_queue', 10, 'reliable', 'transient_local',
    'subscribers of the schedule get the latest at once (transient local) and every later '
    'one, even when several arrive before their callback runs')
SAMPLES = QosProfile(
    'samples', 5000, 'reliable', 'volatile',
    'simulated state and tracking at up to 1 kHz: reliable, so a reliable reader (the '
    'recorder) gets what the transport lost under CPU load re-sent (best-effort readers lost '
    '20-70 ms windows at a load of 5-11 on 2 cores, a reliable one none; bench/'
    'bench_recorder.py); 5 s kept, longer than the 3 s between a Fast DDS writer\'s '
    'heartbeats (with 1000 a 0.67 s window was lost at a load of 10.6); a keep-last writer '
    'never blocks on a reader; best-effort subscribers match it too')
SENSOR_DATA = QosProfile(
    'sensor_data', 100, 'best_effort', 'volatile',
    'measurements where a late sample is worth less than the next one (ROS sensor-data '
    'QoS), deep enough for the bursts of a fast simulation')
CAMERA = QosProfile(
    'camera', 5, 'best_effort', 'volatile',
    "camera frames and their camera_info: ROS's sensor-data QoS (rmw_qos_profile_sensor_data, "
    'keep last 5), what camera drivers such as v4l2_camera offer and best-effort matches '
    'from any driver; a tracker that falls behind takes the newest frames instead of queueing '
    'megabytes of old ones, and the frames it misses show as gaps in the stamps, counted as '
    'dropped')
CLOCK = QosProfile(
    'clock', 1, 'best_effort', 'volatile',
    'as Gazebo and rosbag2 publish /clock and rclpy\'s time source subscribes: only the '
    'latest time matters')
PROGRESS = QosProfile(
    'progress', 1000, 'reliable', 'transient_local',
    'lockstep progress (capsubot_common.lockstep): reliable, and a participant that joins '
    'late gets where each one is at once (transient local); 1000 kept, about 25 s of one '
    'participant\'s progress, longer than the 3 s a Fast DDS writer takes to repair a lost '
    'sample (a progress lost for good would give a /cmd_vel the wrong instant)')
PROGRESS_QUEUE = QosProfile(
    'progress_queue', 1000, 'reliable', 'transient_local',
    'a participant takes every progress of every other one, even when it was busy while '
    'several arrived')
DIAGNOSTICS = QosProfile(
    'diagnostics', 10, 'reliable', 'volatile',
    'status arrays at about 1 Hz, as diagnostic_updater publishes them')
ROS_DEFAULT = QosProfile(
    'ros_default', 10, 'reliable', 'volatile',
    "rcl's default, set by rcl_lifecycle for transition events, not by the suite")
PARAMETER_EVENTS_QOS = QosProfile(
    'parameter_events', 1000, 'reliable', 'volatile',
    'set by rcl for /parameter_events, not by the suite')
ROSOUT = QosProfile(
    'rosout', 1000, 'reliable', 'transient_local',
    'set by rcl for /rosout, not by the suite')
PROFILES = (COMMANDS, COMMAND_QUEUE, LATCHED, LATCHED_HISTORY, SCHEDULE_QUEUE, SAMPLES, SENSOR_DATA, CAMERA,
            CLOCK, PROGRESS, PROGRESS_QUEUE,
            DIAGNOSTICS, ROS_DEFAULT, PARAMETER_EVENTS_QOS, ROSOUT)


@dataclasses.dataclass(frozen=True)
class Topic:
    """One topic of the suite (see the module docstring)."""

    name: str
    type: str
    qos: QosProfile
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    description: str
    subscription: QosProfile | None = None

    @property
    def subscription_qos(self) -> QosProfile:
        return self.subscription or self.qos

    def qualified(self, namespace: str) -> str:
        """The topic's fully qualified name for nodes in `namespace`."""
        return names.qualify(self.name, namespace)


CMD_VEL = Topic(
    names.CMD_VEL, 'geometry_msgs/msg/Twist', COMMANDS,
    ('capsubot drive', 'a user'), ('controller_node', 'recorder'),
    'the velocity command: linear.x in m/s, its sign the direction')
PWM = Topic(
    names.PWM, 'capsubot_msgs/msg/PwmCommand', COMMANDS,
    ('controller_node', 'capsubot pwm', 'capsubot sweep'), ('driver_node', 'recorder'),
    'the PWM point to drive: period (s), duty (-), amplitude (V; 0 stops), re-sent while '
    "driving (the driver's command_timeout)", subscription=COMMAND_QUEUE)
SCHEDULE = Topic(
    names.SCHEDULE, 'capsubot_msgs/msg/VoltageSchedule', LATCHED_HISTORY,
    ('driver_node', 'capsubot up'), ('sim_node', 'controller_node', 'capsubot up', 'recorder'),
    'the voltage list the output runs (V per step of s) and from when; capsubot up latches '
    'an output-off one when the driver died', subscription=SCHEDULE_QUEUE)
SUBSTITUTE_SCHEDULE_SEQUENCE = 2 ** 63
"""The `sequence` of the output-off schedule `capsubot up` latches on capsubot/schedule for a
driver that died: above any the driver counts (+1 per schedule from 1), so a simulator takes
it as the latest, and the analysis does not read it as schedules missing in between."""
SUPPLY_STATE = Topic(
    names.SUPPLY_STATE, 'capsubot_msgs/msg/SupplyState', LATCHED_HISTORY,
    ('driver_node',), ('capsubot up', 'capsubot pwm', 'capsubot sweep', 'capsubot drive', 'recorder'),
    'what the output does: lifecycle state, connection, measured voltage (V) and current '
    '(A), the last rejection and stop reason', subscription=LATCHED)
STATE = Topic(
    names.STATE, 'capsubot_msgs/msg/CapsuleState', SAMPLES,
    ('sim_node',), ('camera_sim_node', 'recorder'),
    'the simulated robot: positions (m), velocities (m/s), force and friction (N), voltage '
    '(V), at state_rate (Hz) of simulated time')
TRACKING = Topic(
    names.TRACKING, 'capsubot_msgs/msg/Tracking', SAMPLES,
    ('sim_node', 'tracker_node'), ('controller_node', 'recorder'),
    'marker positions of housing and core (m) stamped at the exposure, at the camera rate; '
    'tracker_node publishes one per frame in which both markers were found, none otherwise. '
    'The tracker offers the samples QoS as the simulator does: the positions are what a '
    'recording of the robot holds, so a reliable reader gets what the transport lost re-sent, '
    'and a keep-last writer never waits for the controller\'s best-effort reader',
    subscription=SENSOR_DATA)
SIM_TRACKING = Topic(
    names.SIM_TRACKING, 'capsubot_msgs/msg/Tracking', SAMPLES,
    ('sim_node (remapped from capsubot/tracking)',), ('recorder',),
    "the simulator's exact marker positions while the simulated camera and tracker_node "
    'measure the robot instead (capsubot up --camera-sim): the truth beside the measurement')
IMAGE_RAW = Topic(
    names.IMAGE_RAW, 'sensor_msgs/msg/Image', CAMERA,
    ('a ROS camera driver', 'camera_sim_node'), ('tracker_node',),
    'camera frames (mono8, bgr8, rgb8, yuv422/uyvy, yuyv, ...) stamped at the exposure; '
    'capsubot up does not record them (recorder exclude)')
CAMERA_INFO = Topic(
    names.CAMERA_INFO, 'sensor_msgs/msg/CameraInfo', CAMERA,
    ('a ROS camera driver',), ('tracker_node',),
    "the camera's intrinsics and lens distortion, beside image_raw (tracker_node with "
    'use_camera_info')
CONTROLLER_STATUS = Topic(
    names.CONTROLLER_STATUS, 'capsubot_msgs/msg/ControllerStatus', COMMANDS,
    ('controller_node',), ('capsubot up', 'recorder'),
    'commanded, target, predicted and measured velocity (m/s) and the chosen point, at '
    'publish_rate (Hz)')
CLOCK_TOPIC = Topic(
    names.CLOCK, 'rosgraph_msgs/msg/Clock', CLOCK,
    ('sim_node', 'player'),
    ('sim_node', 'every node with use_sim_time', 'recorder', 'capsubot drive'),
    'simulated time (publish_clock true), or the bag time being replayed (player clock true)')
LOCKSTEP_PROGRESS = Topic(
    names.LOCKSTEP_PROGRESS, 'capsubot_msgs/msg/LockstepProgress', PROGRESS,
    ('sim_node', 'controller_node', 'driver_node', 'recorder', 'capsubot drive', 'capsubot pwm',
     'capsubot sweep'),
    ('sim_node', 'controller_node', 'driver_node', 'recorder', 'capsubot drive', 'capsubot pwm',
     'capsubot sweep'),
    'lockstep simulated time (sim_node pacing lockstep): how far each participant is done '
    '(s of simulated time) and how many messages it published on each topic',
    subscription=PROGRESS_QUEUE)
DIAGNOSTICS_TOPIC = Topic(
    names.DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', DIAGNOSTICS,
    ('sim_node', 'driver_node', 'recorder', 'tracker_node', 'capsubot up'),
    ('driver_node', 'capsubot up', 'recorder'),
    "each node's status (hardware_id: whose); the driver and capsubot up read the "
    "simulator's (a rejected schedule is a fault; the keep-up check)")
TRANSITION_EVENT = Topic(
    names.DRIVER_NODE + '/transition_event', 'lifecycle_msgs/msg/TransitionEvent', ROS_DEFAULT,
    ('driver_node',), ('recorder',),
    "the driver's lifecycle transitions (published by rclpy's lifecycle node)")
ROSOUT_TOPIC = Topic(
    names.ROSOUT, 'rcl_interfaces/msg/Log', ROSOUT, ('every node',), ('recorder',),
    'log messages (rcl)')
PARAMETER_EVENTS = Topic(
    names.PARAMETER_EVENTS, 'rcl_interfaces/msg/ParameterEvent', PARAMETER_EVENTS_QOS,
    ('every node',), ('recorder',), 'parameter changes (rclpy)')

TOPICS = (CMD_VEL, PWM, SCHEDULE, SUPPLY_STATE, STATE, TRACKING, SIM_TRACKING, IMAGE_RAW,
          CAMERA_INFO, CONTROLLER_STATUS, CLOCK_TOPIC, LOCKSTEP_PROGRESS, DIAGNOSTICS_TOPIC,
          TRANSITION_EVENT, ROSOUT_TOPIC, PARAMETER_EVENTS)


def topic(name: str) -> Topic:
    """The table's entry for `name` (relative or global, as in the table)."""
    for entry in TOPICS:
        if entry.name == name:
            return entry
    raise KeyError(f'{name} is not a topic of the suite')


def _escape(text: str) -> str:
    return text.replace('|', '\\|')


def markdown() -> str:
    """The topics and the QoS profiles as Markdown tables (the generated docs/topics.md)."""
    lines = ['| Topic | Type | QoS (publishers) | QoS (subscribers) | Published by | '
             'Subscribed by | Description |', '|---|---|---|---|---|---|---|']
    for entry in TOPICS:
        lines.append(f'| `{entry.name}` | `{entry.type}` | {entry.qos.name} | '
                     f'{entry.subscription_qos.name} | {", ".join(entry.publishers)} | '
                     f'{", ".join(entry.subscribers)} | {_escape(entry.description)} |')
    lines += ['', '| QoS profile | History | Depth | Reliability | Durability | Why |',
              '|---|---|---|---|---|---|']
    for profile in PROFILES:
        lines.append(f'| {profile.name} | {profile.history} | {profile.depth} | '
                     f'{profile.reliability} | {profile.durability} | {_escape(profile.reason)} |')
    return '\n'.join(lines) + '\n'
