"""Launch descriptions built from the same plan as `capsubot up`.

Used by launch/sim.launch.py and launch/supply.launch.py (ros2 launch on a
full ROS 2 Jazzy, or with the command-line tools installed into the venv).

- Each file declares only its own arguments: sim.launch.py has no
  `resource`; supply.launch.py requires `resource` and has no simulated time.
- The nodes are plain `Node` / `LifecycleNode` actions, so `ros2 launch -p`
  shows them; what depends on the arguments (the overrides of plan.py, the
  user's parameter file) is filled in by two substitutions at launch time:
  `PlannedOverrides` (the node's overrides, as a parameter file) and
  `UserParameterFile` (the `params:=` file, for the nodes it has a section
  for). A missing `params:=` file, a section for no node, or inconsistent
  arguments stop the launch with the reason before any node starts
  (`CheckArguments`, the first action).
- The camera path: tracker_node (supply.launch.py `tracker:=true` or
  `tracker_params:=FILE`; sim.launch.py `camera_sim:=true`, with
  camera_sim_node filming the simulator, whose tracking is then remapped to
  capsubot/sim_tracking by `SimTrackingName`); `TrackerParameterFile` gives
  the tracker its `tracker_params:=` file.
- The driver is configured once at start and activated once, when that first
  configure has succeeded (`configuring` -> `inactive`); the handler is gone
  after the first configure, whatever its outcome, so a later deactivate
  sticks and an operator's cleanup + configure leaves the driver inactive.
- `namespace:=/rail1` (or a PushRosNamespace around the include, or both:
  a relative `namespace:=` goes under the pushed one, as launch_ros does)
  puts the whole suite of one robot under that namespace; the plan is made
  for the namespace the nodes get (the recorder's selection, the declared
  topics).
"""
from __future__ import annotations

import pathlib
import tempfile

import yaml

from capsubot_bringup.plan import NodeSpec, UpOptions, check_params_file, config_directory, parse_real_time_factor, plan
from capsubot_common import names
from capsubot_common.node_args import section_matches

COMMON_ARGUMENTS = {
    'params': ('', 'ROS parameter YAML with per-node sections applied over the defaults '
                   '(it must exist; each section must name a node of the suite)'),
    'record': ('', 'record every topic to this rosbag2 MCAP directory (empty: no recording)'),
    'map': ('', 'velocity map file for the controller'),
    'model': ('', 'model file of the robot (controller, and simulator with the sim backend)'),
    'closed_loop': ('', 'true/false: closed-loop velocity control from tracking (empty: the '
                        'parameter files decide)'),
    'namespace': ('', 'ROS namespace of the suite, e.g. /rail1 (empty: the root, or the one a '
                      'PushRosNamespace around this file gives; a relative one goes under it)'),
    'tracker_params': ('', 'parameter file of tracker_node (a tracker_node section: source, '
                           'rail_calibration, markers...) over the installed tracker.yaml'),
}
SIM_ARGUMENTS = {
    **COMMON_ARGUMENTS,
    'sim_time': ('false', 'simulated time: the simulator publishes /clock'),
    'real_time_factor': ('1.0', 'with sim_time: simulated seconds per wall second, '
                                '0 = as fast as possible; max = lockstep as fast as the nodes '
                                'allow'),
    'pacing': ('', 'with sim_time: wall (the clock waits for nobody) or lockstep (it waits '
                   'for every node; real_time_factor its upper bound); empty: wall, lockstep '
                   'with real_time_factor max'),
    'camera_sim': ('false', "true: film the simulated robot (camera_sim_node) and track it "
                            "(tracker_node -> capsubot/tracking); the simulator's own tracking goes "
                            'to capsubot/sim_tracking'),
}
SUPPLY_ARGUMENTS = {
    'resource': (None, 'VISA resource string of the supply, e.g. TCPIP::192.0.2.10::5025::SOCKET '
                       '(required)'),
    **COMMON_ARGUMENTS,
    'tracker': ('false', 'true: start tracker_node beside the driver (a camera driver on image_raw, '
                         'or its source parameter); also started when tracker_params is given'),
}
ARGUMENTS = {'sim': SIM_ARGUMENTS, 'scpi': SUPPLY_ARGUMENTS}


def effective_namespace(pushed: str | None, argument: str) -> str:
    """The namespace launch_ros gives a Node(namespace=argument) under a pushed ros_namespace:
    an absolute argument as it is, a relative one under the pushed namespace."""
    argument = argument.strip()
    if argument.startswith('/'):
        return argument
    parts = [part.strip('/') for part in (pushed or '', argument) if part.strip('/')]
    return '/' + '/'.join(parts)


def options_from_arguments(backend: str, values: dict[str, str], pushed_namespace: str | None = None
                           ) -> UpOptions:
    """UpOptions from the launch-argument strings of `backend`'s launch file (and the
    namespace a PushRosNamespace gave, if any).

    Inconsistent arguments raise the same ValueError as `capsubot up`.
    """
    def flag(name: str) -> bool | None:
        text = values.get(name, '').strip().lower()
        if text == '':
            return None
        if text not in ('true', 'false'):
            raise ValueError(f'{name} must be true or false, got {values[name]!r}')
        return text == 'true'
    real_time_factor, implied_pacing = parse_real_time_factor(values.get('real_time_factor', '1.0'))
    asked = values.get('pacing', '').strip()
    if implied_pacing and asked == 'wall':
        raise ValueError('real_time_factor max is lockstep; it cannot go with pacing wall')
    tracker_params = values.get('tracker_params', '')
    tracker = tracker_params if flag('tracker') or tracker_params else None
    return UpOptions(backend=backend, resource=values.get('resource', ''),
                     pacing=implied_pacing or asked or 'wall',
                     params_file=values['params'] or None, record=values['record'] or None,
                     sim_time=bool(flag('sim_time')), real_time_factor=real_time_factor,
                     map_file=values['map'], closed_loop=flag('closed_loop'), model_file=values['model'],
                     namespace=effective_namespace(pushed_namespace, values.get('namespace', '')),
                     tracker=tracker, camera_sim=bool(flag('camera_sim')))


def _arguments(context, backend: str) -> dict[str, str]:
    from launch.substitutions import LaunchConfiguration
    return {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS[backend]}


def _planned(context, backend: str) -> list[NodeSpec]:
    pushed = context.launch_configurations.get('ros_namespace')
    return plan(options_from_arguments(backend, _arguments(context, backend), pushed),
                config_directory())


def _launch_classes():
    """The launch actions and substitutions of the suite; launch is imported only here, so
    that plan-level code (and its tests) need no launch install."""
    from launch.action import Action
    from launch.substitution import Substitution

    class CheckArguments(Action):
        """First action: refuse bad arguments (ValueError ends the launch with the reason)."""

        def __init__(self, backend: str, **kwargs):
            super().__init__(**kwargs)
            self.backend = backend

        def execute(self, context):
            _planned(context, self.backend)
            return None

    class PlannedOverrides(Substitution):
        """A parameter file with the overrides plan.py gives `node` for these arguments."""

        def __init__(self, backend: str, node: str):
            super().__init__()
            self.backend, self.node = backend, node

        def describe(self) -> str:
            return f'PlannedOverrides({self.node})'

        def perform(self, context) -> str:
            spec = next(s for s in _planned(context, self.backend) if s.name == self.node)
            handle = tempfile.NamedTemporaryFile('w', prefix=f'capsubot_{self.node}_',
                                                 suffix='.yaml', delete=False)
            with handle:
                # '/**': the file is this node's alone, in whatever namespace it runs.
                yaml.safe_dump({'/**': {'ros__parameters': dict(spec.parameters)}}, handle)
            return handle.name

    class UserParameterFile(Substitution):
        """The `params:=` file if it has a section for `node`, else the node's own defaults
        file again (applying it twice changes nothing)."""

        def __init__(self, node: str, defaults: str):
            super().__init__()
            self.node, self.defaults = node, defaults

        def describe(self) -> str:
            return f'UserParameterFile({self.node}, LaunchConfig(params))'

        def perform(self, context) -> str:
            from launch.substitutions import LaunchConfiguration
            path = LaunchConfiguration('params').perform(context)
            if not path:
                return self.defaults
            namespace = effective_namespace(context.launch_configurations.get('ros_namespace'),
                                            LaunchConfiguration('namespace').perform(context))
            sections = check_params_file(path, names.check_namespace(namespace, 'namespace'))
            if any(section_matches(s, names.qualify(self.node, namespace)) for s in sections):
                return str(pathlib.Path(path).resolve())
            return self.defaults

    class TrackerParameterFile(Substitution):
        """The `tracker_params:=` file (checked by the plan), else the tracker's own defaults
        file again."""

        def __init__(self, defaults: str):
            super().__init__()
            self.defaults = defaults

        def describe(self) -> str:
            return 'TrackerParameterFile(LaunchConfig(tracker_params))'

        def perform(self, context) -> str:
            from launch.substitutions import LaunchConfiguration
            path = LaunchConfiguration('tracker_params').perform(context)
            return str(pathlib.Path(path).resolve()) if path else self.defaults

    class SimTrackingName(Substitution):
        """Where sim_node's capsubot/tracking goes: capsubot/sim_tracking while the simulated
        camera and the tracker measure the robot, else where it always goes."""

        def describe(self) -> str:
            return 'SimTrackingName(LaunchConfig(camera_sim))'

        def perform(self, context) -> str:
            spec = next(s for s in _planned(context, 'sim') if s.name == 'sim_node')
            return dict(spec.remappings).get(names.TRACKING, names.TRACKING)

    return CheckArguments, PlannedOverrides, UserParameterFile, TrackerParameterFile, SimTrackingName


def _activate_once_configured(node) -> list:
    """The handler that activates `node` after its first configure, if that succeeded; it
    handles one configure only, so an operator's later configure leaves the node inactive.
    (A handler class, not an OpaqueFunction, so that `ros2 launch -p` shows what it emits.)"""
    import lifecycle_msgs.msg
    from launch.actions import EmitEvent, LogInfo, RegisterEventHandler
    from launch.events import matches_action
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState

    class OnFirstConfigure(OnStateTransition):
        """Handles the first configuring -> inactive/unconfigured; activates on the first."""

        def handle(self, event, context):
            entities = super().handle(event, context)  # unregisters itself: handle_once
            if event.goal_state == 'inactive':
                return entities
            return [LogInfo(msg='the first configure failed: the launch file does not '
                                'activate the node (configure and activate it by hand)')]

    activate = EmitEvent(event=ChangeState(
        lifecycle_node_matcher=matches_action(node),
        transition_id=lifecycle_msgs.msg.Transition.TRANSITION_ACTIVATE))
    return [RegisterEventHandler(OnFirstConfigure(
        target_lifecycle_node=node, start_state='configuring', handle_once=True,
        entities=[activate]))]


def node_actions(backend: str) -> list:
    """CheckArguments, the suite's Node/LifecycleNode actions, and the driver's activation."""
    import lifecycle_msgs.msg
    from launch.actions import EmitEvent
    from launch.conditions import IfCondition
    from launch.events import matches_action
    from launch.substitutions import LaunchConfiguration, NotEqualsSubstitution, OrSubstitution
    from launch_ros.actions import LifecycleNode, Node
    from launch_ros.events.lifecycle import ChangeState

    (CheckArguments, PlannedOverrides, UserParameterFile, TrackerParameterFile,
     SimTrackingName) = _launch_classes()
    # Every node the file can start (the recorder only with record:=..., the tracker and the
    # simulated camera only when asked for).
    everything = plan(UpOptions(backend=backend, resource='TCPIP::placeholder::5025::SOCKET'
                                if backend == 'scpi' else '', record='record',
                                tracker='' if backend == 'scpi' else None,
                                camera_sim=backend == 'sim'), config_directory())
    conditions = {'recorder': NotEqualsSubstitution(LaunchConfiguration('record'), '')}
    if backend == 'sim':
        conditions['tracker_node'] = conditions['camera_sim_node'] = LaunchConfiguration('camera_sim')
    else:
        conditions['tracker_node'] = OrSubstitution(
            LaunchConfiguration('tracker'), NotEqualsSubstitution(LaunchConfiguration('tracker_params'), ''))
    actions: list = [CheckArguments(backend)]
    for spec in everything:
        defaults = spec.params_files[0]
        common = dict(package=spec.package, executable=spec.executable, name=spec.name,
                      namespace=LaunchConfiguration('namespace'), output='screen',
                      parameters=[defaults, UserParameterFile(spec.name, defaults),
                                  PlannedOverrides(backend, spec.name)])
        if spec.name in conditions:
            common['condition'] = IfCondition(conditions[spec.name])
        if spec.name == 'tracker_node':
            common['parameters'].insert(1, TrackerParameterFile(defaults))
        if spec.remappings:
            common['remappings'] = [(source, SimTrackingName()) for source, _ in spec.remappings]
        if not spec.lifecycle:
            actions.append(Node(**common))
            continue
        node = LifecycleNode(**common)
        actions += [node, *_activate_once_configured(node)]
        actions.append(EmitEvent(event=ChangeState(
            lifecycle_node_matcher=matches_action(node),
            transition_id=lifecycle_msgs.msg.Transition.TRANSITION_CONFIGURE)))
    return actions


def generate(backend: str):
    """The LaunchDescription of `backend`'s launch file."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument

    arguments = []
    for name, (default, text) in ARGUMENTS[backend].items():
        extra = {} if default is None else {'default_value': default}
        arguments.append(DeclareLaunchArgument(name, description=text, **extra))
    return LaunchDescription([*arguments, *node_actions(backend)])
