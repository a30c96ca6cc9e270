"""Which nodes make up the suite, with which parameters (no ROS imports).

`capsubot up` and the launch files both build their node list here, so the
two always start the same nodes with the same parameter files and overrides.
The user's parameter file must exist and every section of it must be for a
node of the suite (a `driver:` section would otherwise be silently ignored);
it is handed only to the nodes it has a section for, since every node
refuses a file without one.

With a namespace (`capsubot up --namespace /rail1`, a launch file's
`namespace:=` or PushRosNamespace) every node starts with `-r __ns:=/rail1`:
the nodes' relative names (capsubot_common.names) go under it, the global
ones (/clock, /diagnostics, /rosout, /parameter_events) stay, and the
recorder records the namespace's topics and the global ones only.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
from dataclasses import dataclass, field

from capsubot_common import names, topics
from capsubot_common.node_args import check_parameter_files, file_sections, section_matches

BACKENDS = ('sim', 'scpi')
NODE_NAMES = ('recorder', 'sim_node', 'driver_node', 'controller_node', 'tracker_node',
              'camera_sim_node')
# With the simulated camera the simulator's own tracking goes to another name, so that
# capsubot/tracking is the camera tracker's alone (the simulator's stays recorded beside it).
SIM_TRACKING_REMAP = (names.TRACKING, names.SIM_TRACKING)
# A schedule must reach the simulator before its start time. In simulated time the way
# from the controller to the simulator (DDS, three processes) counts real_time_factor times
# over, so the driver's schedule_lead_time gets a budget of wall time at the chosen factor,
# within simulated-time bounds; as fast as possible the simulator waits for nobody and the
# lower bound applies.
SIM_TIME_SCHEDULE_LEAD = 0.1        # s of simulated time: the least lead in simulated time
SIM_TIME_SCHEDULE_LEAD_MAX = 0.5    # s of simulated time: the most (adds to the closed loop's delay)
SIM_TIME_SCHEDULE_LEAD_WALL = 0.05  # s of wall time
# The watchdogs count ROS time: in simulated time a node starved of CPU for a wall-clock
# moment looks silent for real_time_factor times as long, so in simulated time each gets a
# budget of *wall* time at the chosen factor, within simulated-time bounds (the upper one
# also as fast as possible, factor 0).
SIM_TIME_DRIVER_WATCHDOG_WALL = 1.0      # s: the driver's command_timeout, 0.5-10 simulated s
SIM_TIME_CONTROLLER_WATCHDOG_WALL = 2.0  # s: the controller's command_timeout, 1-20 simulated s
                                         # (a command-line cmd_vel publisher stalling must not
                                         # stop a run)


# Lockstep simulated time (sim_node pacing lockstep): the nodes wait for each other, so no
# budget of wall time is needed. The schedule lead is then only how far the simulator may
# compute ahead of the driver (the pipelining that makes it fast; it adds to the closed
# loop's delay); the watchdogs count simulated time as a real supply's count real time.
PACINGS = ('wall', 'lockstep')
AS_FAST_AS_ALLOWED = 'max'  # --real-time-factor max: lockstep, as fast as the nodes allow
LOCKSTEP_SCHEDULE_LEAD = 0.1               # s of simulated time
LOCKSTEP_DRIVER_COMMAND_TIMEOUT = 1.0      # s of simulated time
LOCKSTEP_CONTROLLER_COMMAND_TIMEOUT = 1.0  # s of simulated time


def parse_real_time_factor(text: str) -> tuple[float, str | None]:
    """(factor, pacing) of a --real-time-factor / real_time_factor value: 'max' is lockstep
    as fast as the nodes allow (factor 0); a number keeps the pacing asked for (None)."""
    if str(text).strip().lower() == AS_FAST_AS_ALLOWED:
        return 0.0, 'lockstep'
    try:
        return float(text), None
    except ValueError:
        raise ValueError(f'real_time_factor must be a number or {AS_FAST_AS_ALLOWED!r}, got '
                         f'{text!r}') from None


def _wall_budget(real_time_factor: float, wall_s: float, low_s: float, high_s: float) -> float:
    """Simulated seconds that are `wall_s` of wall time at this factor, within [low_s, high_s]."""
    if real_time_factor <= 0.0:  # as fast as possible
        return high_s
    return min(high_s, max(low_s, wall_s * real_time_factor))


def sim_time_driver_command_timeout(real_time_factor: float) -> float:
    """The driver's command_timeout (simulated s) in simulated time at this factor."""
    return _wall_budget(real_time_factor, SIM_TIME_DRIVER_WATCHDOG_WALL, 0.5, 10.0)


def sim_time_schedule_lead(real_time_factor: float) -> float:
    """The driver's schedule_lead_time (simulated s) in simulated time at this factor."""
    if real_time_factor <= 0.0:
        return SIM_TIME_SCHEDULE_LEAD
    return _wall_budget(real_time_factor, SIM_TIME_SCHEDULE_LEAD_WALL, SIM_TIME_SCHEDULE_LEAD,
                        SIM_TIME_SCHEDULE_LEAD_MAX)


def sim_time_controller_command_timeout(real_time_factor: float) -> float:
    """The controller's command_timeout (simulated s) in simulated time at this factor."""
    return _wall_budget(real_time_factor, SIM_TIME_CONTROLLER_WATCHDOG_WALL, 1.0, 20.0)


@dataclass(frozen=True)
class SuiteTopic:
    """A topic of the suite as the recorder declares it: name, type and the reliability and
    durability its publishers offer."""

    name: str
    type: str
    reliability: str
    durability: str

    @classmethod
    def of(cls, topic: topics.Topic, offered: topics.QosProfile | None = None) -> SuiteTopic:
        """The table's `topic`, offered with its publishers' QoS (or `offered`)."""
        qos = offered or topic.qos
        return cls(topic.name, topic.type, qos.reliability, qos.durability)

    def declaration(self) -> str:
        """The recorder's `declared_topics` item."""
        return f'{self.name} {self.type} {self.reliability} {self.durability}'

    def qualified(self, namespace: str) -> SuiteTopic:
        """This topic with its fully qualified name for nodes in `namespace`."""
        return SuiteTopic(names.qualify(self.name, namespace), self.type, self.reliability,
                          self.durability)


# Every topic the suite's nodes (and a user's cmd_vel or a tracker) publish, with the QoS
# their publishers offer (capsubot_common.topics). The recorder subscribes to them at start.
COMMON_TOPICS = tuple(SuiteTopic.of(topic) for topic in (
    topics.CMD_VEL, topics.PWM, topics.SCHEDULE, topics.SUPPLY_STATE, topics.CONTROLLER_STATUS,
    topics.DIAGNOSTICS_TOPIC, topics.TRANSITION_EVENT, topics.ROSOUT_TOPIC,
    topics.PARAMETER_EVENTS))
# The simulator publishes state and tracking reliably (so the recorder gets what the transport
# loses under load re-sent); a tracker beside a real supply publishes best effort, which a
# best-effort subscription serves whatever it offers.
SIM_TOPICS = (SuiteTopic.of(topics.STATE), SuiteTopic.of(topics.TRACKING))
# Beside a real supply without tracker_node a lab's own tracker may publish tracking best
# effort, which only a best-effort subscription matches; tracker_node offers it reliably.
OTHER_TRACKER_TOPICS = (SuiteTopic.of(topics.TRACKING, offered=topics.SENSOR_DATA),)
TRACKER_TOPICS = (SuiteTopic.of(topics.TRACKING),)
CAMERA_SIM_TOPICS = (SuiteTopic.of(topics.STATE), SuiteTopic.of(topics.SIM_TRACKING),
                     SuiteTopic.of(topics.TRACKING))
# Camera frames are not recorded by default (240 frames/s of 640x480 are ~70 MB/s); a
# recorder `exclude` in the user's parameter file replaces this one.
CAMERA_TOPICS = (names.IMAGE_RAW, names.CAMERA_INFO)
LOCKSTEP_TOPIC = SuiteTopic.of(topics.LOCKSTEP_PROGRESS)
CLOCK_TOPIC = SuiteTopic.of(topics.CLOCK_TOPIC)


@dataclass(frozen=True)
class UpOptions:
    """What the user asked `capsubot up` (or a launch file) for."""

    backend: str = 'sim'
    resource: str = ''
    params_file: str | None = None
    record: str | None = None
    sim_time: bool = False
    real_time_factor: float = 1.0
    map_file: str = ''
    closed_loop: bool | None = None
    model_file: str = ''
    sim_model_file: str = ''  # the robot the simulator plays, when not model_file
    namespace: str = names.ROOT
    # Simulated time from the clock of a suite already running on the domain (its simulator
    # publishes /clock); ours follows it. real_time_factor is then the owner's (for timings).
    follow_clock: bool = False
    channel: int | None = None  # the supply's output channel (None: the parameter files')
    shared_instrument: bool = False  # other drivers use other channels of the same supply
    # The camera tracker: its parameter file (a tracker_node section; '' = the installed
    # tracker.yaml only), None for none. With the sim backend it needs the simulated camera.
    tracker: str | None = None
    camera_sim: bool = False  # camera_sim_node films the simulator; tracker_node tracks it
    # wall: simulated time at real_time_factor; lockstep: the simulator also waits for the
    # nodes (capsubot_common.lockstep), real_time_factor its upper bound (0: none).
    pacing: str = 'wall'
    # Lockstep: further nodes (names in the suite's namespace, or fully qualified) the
    # simulator waits for from the start, e.g. `capsubot_drive` for a run to be repeatable.
    lockstep_wait_for: tuple[str, ...] = ()

    def __post_init__(self):
        if self.channel is not None and not 1 <= self.channel <= 4:
            raise ValueError(f'channel must be 1..4 (the supply output), got {self.channel}')
        if (self.channel is not None or self.shared_instrument) and self.backend != 'scpi':
            raise ValueError('channel / shared_instrument: only the scpi backend drives a '
                             'supply channel')
        object.__setattr__(self, 'namespace', names.check_namespace(self.namespace, 'namespace'))
        if self.follow_clock and not (self.sim_time and self.backend == 'sim'):
            raise ValueError('follow_clock: following another simulator\'s /clock needs simulated '
                             'time (--sim-time) and the sim backend')
        if self.backend not in BACKENDS:
            raise ValueError(f'backend must be one of {BACKENDS}, got {self.backend!r}')
        if self.backend == 'scpi' and not self.resource:
            raise ValueError('resource: the scpi backend needs a VISA resource string, '
                             'e.g. TCPIP::192.0.2.10::5025::SOCKET')
        if self.sim_model_file and self.backend != 'sim':
            raise ValueError('sim_model: only the simulator (sim backend) plays a model file; a '
                             'real supply drives the robot itself')
        if self.sim_time and self.backend != 'sim':
            raise ValueError('sim_time: simulated time needs the sim backend (the simulator '
                             'publishes /clock); a real supply runs on the wall clock')
        if self.camera_sim and self.backend != 'sim':
            raise ValueError('camera_sim: the simulated camera films the simulator; with a real '
                             'supply give the real camera to the tracker (--tracker FILE)')
        if self.tracker is not None and self.backend == 'sim' and not self.camera_sim:
            raise ValueError('tracker: with the sim backend the simulator publishes '
                             'capsubot/tracking itself; a tracker needs frames: add the simulated '
                             'camera (--camera-sim)')
        if self.tracker:
            if not pathlib.Path(self.tracker).is_file():
                raise ValueError(f'tracker: parameter file {self.tracker} does not exist')
            check_parameter_files(names.qualify('tracker_node', self.namespace), [self.tracker])
        if not (math.isfinite(self.real_time_factor) and self.real_time_factor >= 0):
            raise ValueError(f'real_time_factor must be >= 0 (0 = as fast as possible), '
                             f'got {self.real_time_factor}')
        if self.real_time_factor != 1.0 and not self.sim_time:
            raise ValueError('real_time_factor: only simulated time (--sim-time) can run at '
                             'another rate than the wall clock')
        if self.pacing not in PACINGS:
            raise ValueError(f'pacing must be one of {PACINGS}, got {self.pacing!r}')
        if self.pacing == 'lockstep' and not self.sim_time:
            raise ValueError('pacing lockstep: only simulated time (--sim-time) can wait for the '
                             'nodes; a real supply runs on the wall clock')
        if self.pacing == 'lockstep' and self.follow_clock:
            raise ValueError('pacing lockstep belongs to the clock owner; a suite that follows '
                             'another\'s /clock (--follow-clock) runs beside it, not in its lockstep')
        if self.lockstep_wait_for and self.pacing != 'lockstep':
            raise ValueError('lockstep_wait_for: only with pacing lockstep')
        if self.pacing == 'lockstep' and self.camera_sim:
            raise ValueError('pacing lockstep with --camera-sim: the simulated camera and the '
                             'tracker do not take part in lockstep yet (they would see frames '
                             'on the wall clock); use wall pacing, e.g. --real-time-factor 1')

    @property
    def lockstep(self) -> bool:
        return self.pacing == 'lockstep'


@dataclass(frozen=True)
class NodeSpec:
    """One node process: executable, parameter files (in order) and overrides."""

    name: str
    package: str
    executable: str
    params_files: tuple[str, ...]
    parameters: dict = field(default_factory=dict)
    lifecycle: bool = False
    remappings: tuple[tuple[str, str], ...] = ()  # (from, to) topic names, relative
    # The node counts as ready once it subscribes to these topics (its inputs),
    # not merely when it appears on the graph (the controller may still be
    # building its map then; the recorder must be subscribed to every topic).
    ready_subscriptions: tuple[str, ...] = ()
    namespace: str = names.ROOT

    @property
    def fully_qualified_name(self) -> str:
        return names.qualify(self.name, self.namespace)


def config_directory() -> pathlib.Path:
    """The installed share/capsubot_bringup/config directory."""
    from ament_index_python.packages import get_package_share_directory
    return pathlib.Path(get_package_share_directory('capsubot_bringup')) / 'config'


def suite_topics(options: UpOptions) -> tuple[SuiteTopic, ...]:
    """The topics of the suite these options start, fully qualified in its namespace: the
    common ones, the simulator's state and tracking with the sim backend (a tracker's
    otherwise: tracker_node's, or best effort from a tracker of the lab's own; with the
    simulated camera the tracker's and the simulator's under its remapped name), /clock in
    simulated time."""
    topics = COMMON_TOPICS
    if options.camera_sim:
        topics += CAMERA_SIM_TOPICS
    elif options.backend == 'sim':
        topics += SIM_TOPICS
    else:
        topics += TRACKER_TOPICS if options.tracker is not None else OTHER_TRACKER_TOPICS
    if options.sim_time:
        topics += (CLOCK_TOPIC,)
    if options.lockstep:
        topics += (LOCKSTEP_TOPIC,)
    return tuple(topic.qualified(options.namespace) for topic in topics)


def recorder_selection(namespace: str) -> dict:
    """The recorder's topic selection for a suite in `namespace`: everything in the root
    namespace (as always); in another one, only its own topics and the global ones, so two
    robots on one domain each get a bag of their own robot."""
    if namespace == names.ROOT:
        return {}
    return {'topics': list(names.GLOBAL_TOPICS), 'regex': '^' + re.escape(namespace) + '/'}


def plan(options: UpOptions, config_dir: pathlib.Path) -> list[NodeSpec]:
    """The suite's nodes in start order.

    The recorder comes first so it misses nothing, the controller next: it may
    load (or, for parameters other than the prepared defaults, build) its
    velocity map, and does so before the simulator runs and competes for the
    CPU; then the tracker (subscribed before frames come) and the simulated
    camera, the simulator and the driver.

    Every node reads its own commented YAML file from `config_dir`, then the
    user's `params_file` (if any, with per-node sections), then the overrides
    the options imply: the time mode (use_sim_time, publish_clock,
    real_time_factor) and the backend, which must agree across the nodes,
    the driver's autostart (off: `capsubot up` activates it), and
    closed_loop, map_file, model_file (controller, and simulator with the
    sim backend unless sim_model_file gives the simulator's) and resource only
    where the options give them.
    """
    user_sections = (check_params_file(options.params_file, options.namespace)
                     if options.params_file else [])
    namespace = options.namespace

    def files(node_file: str, name: str) -> tuple[str, ...]:
        chosen = [str(config_dir / node_file)]
        if any(section_matches(section, names.qualify(name, namespace)) for section in user_sections):
            chosen.append(str(pathlib.Path(options.params_file).resolve()))
        return tuple(chosen)

    sim_time = {'use_sim_time': options.sim_time}
    specs: list[NodeSpec] = []
    if options.record:
        topics = suite_topics(options)
        specs.append(NodeSpec('recorder', 'capsubot_bag', 'recorder', files('recorder.yaml', 'recorder'),
                              {**sim_time, 'output': str(pathlib.Path(options.record).resolve()),
                               'declared_topics': [t.declaration() for t in topics],
                               **recorder_selection(namespace)},
                              ready_subscriptions=tuple(t.name for t in topics),
                              namespace=namespace))
    model = {'model_file': str(pathlib.Path(options.model_file).resolve())} if options.model_file else {}
    controller = {**sim_time, **model}
    if options.lockstep:
        controller['command_timeout'] = LOCKSTEP_CONTROLLER_COMMAND_TIMEOUT
    elif options.sim_time:
        controller['command_timeout'] = sim_time_controller_command_timeout(options.real_time_factor)
    if options.closed_loop is not None:
        controller['closed_loop'] = options.closed_loop
    if options.map_file:
        controller['map_file'] = str(pathlib.Path(options.map_file).resolve())
    specs.append(NodeSpec('controller_node', 'capsubot_controller', 'controller_node',
                          files('controller.yaml', 'controller_node'), controller,
                          ready_subscriptions=(names.qualify(names.CMD_VEL, namespace),),
                          namespace=namespace))
    if options.tracker is not None or options.camera_sim:
        specs += _camera_specs(options, files('tracker.yaml', 'tracker_node'),
                               files('camera_sim.yaml', 'camera_sim_node'), sim_time)
        if options.record:
            _exclude_camera_topics(specs[0])
    if options.backend == 'sim':
        # One clock per domain: a follower's simulator advances to the owner's /clock.
        clock = ({'publish_clock': False, 'use_sim_time': True} if options.follow_clock else
                 {'publish_clock': options.sim_time, 'real_time_factor': float(options.real_time_factor)})
        played = ({'model_file': str(pathlib.Path(options.sim_model_file).resolve())}
                  if options.sim_model_file else model)
        if options.lockstep:
            clock.update(pacing='lockstep', lockstep_participants=lockstep_participants(options))
        specs.append(NodeSpec('sim_node', 'capsubot_sim', 'sim_node', files('sim.yaml', 'sim_node'),
                              {**clock, **played},
                              remappings=(SIM_TRACKING_REMAP,) if options.camera_sim else (),
                              ready_subscriptions=(names.qualify(names.SCHEDULE, namespace),),
                              namespace=namespace))
    driver = {**sim_time, 'backend': options.backend, 'autostart': False}
    if options.lockstep:
        driver['schedule_lead_time'] = LOCKSTEP_SCHEDULE_LEAD
        driver['command_timeout'] = LOCKSTEP_DRIVER_COMMAND_TIMEOUT
    elif options.sim_time:
        driver['schedule_lead_time'] = sim_time_schedule_lead(options.real_time_factor)
        driver['command_timeout'] = sim_time_driver_command_timeout(options.real_time_factor)
    if options.resource:
        driver['resource'] = options.resource
    if options.channel is not None:
        driver['channel'] = options.channel
    if options.shared_instrument:
        driver['shared_instrument'] = True
    specs.append(NodeSpec('driver_node', 'capsubot_driver', 'driver_node', files('driver.yaml', 'driver_node'),
                          driver, lifecycle=True, namespace=namespace))
    return specs


def _camera_specs(options: UpOptions, tracker_files: tuple[str, ...], camera_files: tuple[str, ...],
                  sim_time: dict) -> list[NodeSpec]:
    """tracker_node (its files, then --tracker's), and with the simulated camera
    camera_sim_node; ValueError when the tracker's files give it a source of its own while
    the simulated camera films the robot."""
    if options.tracker:
        tracker_files = (*tracker_files[:1], str(pathlib.Path(options.tracker).resolve()), *tracker_files[1:])
    namespace = options.namespace
    image_raw = names.qualify(names.IMAGE_RAW, namespace)
    tracker = NodeSpec('tracker_node', 'capsubot_tracker', 'tracker_node', tracker_files, dict(sim_time),
                       namespace=namespace)
    source = resolved_parameters(tracker).get('source', '')
    if source and options.camera_sim:
        raise ValueError(f'tracker: source {source!r} in its parameter files, but the simulated camera '
                         'publishes the frames on image_raw: leave source empty with --camera-sim')
    tracker = dataclasses.replace(tracker, ready_subscriptions=() if source else (image_raw,))
    if source and 'play_after_subscribers' not in resolved_parameters(tracker):
        # A video file plays once the suite's own subscribers are matched, so none misses its start.
        tracker.parameters['play_after_subscribers'] = (['recorder'] if options.record else []) + ['controller_node']
    if not options.camera_sim:
        return [tracker]
    return [tracker, NodeSpec('camera_sim_node', 'capsubot_tracker', 'camera_sim_node', camera_files,
                              dict(sim_time), namespace=namespace,
                              ready_subscriptions=(names.qualify(names.STATE, namespace),))]


def _exclude_camera_topics(recorder: NodeSpec) -> None:
    """The recorder leaves the camera's frames out, unless its parameter files say what to exclude."""
    if not resolved_parameters(recorder).get('exclude'):
        qualified = [re.escape(names.qualify(topic, recorder.namespace)) for topic in CAMERA_TOPICS]
        recorder.parameters['exclude'] = '^(' + '|'.join(qualified) + ')$'
def lockstep_participants(options: UpOptions) -> list[str]:
    """The fully qualified nodes a lockstep simulator waits for from the start: the suite's
    recorder, controller and driver, and the ones asked for."""
    own = (['recorder'] if options.record else []) + ['controller_node', 'driver_node']
    return list(dict.fromkeys(names.qualify(name, options.namespace)
                              for name in (*own, *options.lockstep_wait_for)))


def check_params_file(path: str, namespace: str = names.ROOT) -> list[str]:
    """The sections of the user's parameter file; ValueError if it is missing, malformed,
    has a section for no node of the suite, or (in a namespace) none for this suite's nodes.

    In the root namespace every section must apply to a node of the suite. In another one a
    section may be for the same node of another robot (`/rail2/driver_node:` in a file shared
    by the rails), but at least one must apply here: a file of plain `driver_node:` sections
    (the root namespace's) would otherwise change nothing without a word."""
    file = pathlib.Path(path)
    if not file.is_file():
        raise ValueError(f'params: parameter file {path} does not exist')
    sections = file_sections(file)
    if not sections:
        raise ValueError(f'params: {path} has no node sections (write "driver_node:", '
                         '"sim_node:", ... each with "ros__parameters:")')
    here = [section for section in sections
            if any(section_matches(section, names.qualify(name, namespace)) for name in NODE_NAMES)]
    for section in sections:
        last = str(section).strip().rstrip('/').rsplit('/', 1)[-1]
        elsewhere = namespace != names.ROOT and (last in NODE_NAMES or last in ('*', '**'))
        if section not in here and not elsewhere:
            raise ValueError(f'params: section "{section}" of {path} is for no node of the suite '
                             f'({", ".join(NODE_NAMES)})')
    if not here:
        raise ValueError(f'params: no section of {path} ({", ".join(sections)}) is for a node in '
                         f'namespace {namespace}: write "/**/<node>:" or "{namespace}/<node>:" '
                         '(a plain "<node>:" section is the root namespace\'s)')
    return sections


def resolved_parameters(spec: NodeSpec) -> dict:
    """The parameter values the node starts with from its files and overrides (as rcl merges
    them: files in order, matching sections in file order, then the overrides)."""
    import yaml
    values: dict = {}
    for path in spec.params_files:
        content = yaml.safe_load(pathlib.Path(path).read_text()) or {}
        for section, body in content.items():
            if section_matches(str(section), spec.fully_qualified_name) and isinstance(body, dict):
                values.update(body.get('ros__parameters', {}) or {})
    values.update(spec.parameters)
    return values


def ros_arguments(spec: NodeSpec) -> list[str]:
    """The `--ros-args` command-line tail that applies a NodeSpec."""
    args = ['--ros-args', '-r', f'__node:={spec.name}']
    if spec.namespace != names.ROOT:
        args += ['-r', f'__ns:={spec.namespace}']
    for source, target in spec.remappings:
        args += ['-r', f'{source}:={target}']
    for path in spec.params_files:
        args += ['--params-file', path]
    for key, value in spec.parameters.items():
        args += ['-p', f'{key}:={_yaml_scalar(value)}']
    return args


def _yaml_scalar(value) -> str:
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(json.dumps(item) for item in value) + ']'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    return str(value)
