"""Launch descriptions built from the same plan as `capsubot up`.

Used by launch/sim.launch.py and launch/supply.launch.py on machines with a
full ROS 2 Jazzy (ros2 launch). The driver is a LifecycleNode that is
configured, then activated once it reaches `inactive`, as `capsubot up` does
through the lifecycle services.
"""
from __future__ import annotations

from capsubot_bringup.plan import NodeSpec, UpOptions, config_directory, plan

LAUNCH_ARGUMENTS = {
    'resource': ('', 'VISA resource string of the supply (scpi backend)'),
    'params': ('', 'ROS parameter YAML with per-node sections applied over the defaults'),
    'record': ('', 'record every topic to this rosbag2 MCAP directory (empty: no recording)'),
    'sim_time': ('false', 'simulated time: the simulator publishes /clock (sim backend only)'),
    'real_time_factor': ('1.0', 'simulated seconds per wall second, 0 = as fast as possible'),
    'map': ('', 'velocity map file for the controller'),
    'model': ('', 'model file of the robot (controller, and simulator with the sim backend)'),
    'closed_loop': ('', 'true/false: closed-loop velocity control from tracking (empty: the '
                        'parameter files decide)'),
}


def options_from_arguments(backend: str, values: dict[str, str]) -> UpOptions:
    """UpOptions from launch-argument strings (as a LaunchContext gives them).

    Inconsistent arguments (sim_time with the supply, a real-time factor
    without sim_time) raise the same ValueError as `capsubot up`.
    """
    def flag(name: str) -> bool | None:
        text = values[name].strip().lower()
        if text == '':
            return None
        if text not in ('true', 'false'):
            raise ValueError(f'{name} must be true or false, got {values[name]!r}')
        return text == 'true'
    try:
        real_time_factor = float(values['real_time_factor'])
    except ValueError:
        raise ValueError(f"real_time_factor must be a number, got {values['real_time_factor']!r}"
                         ) from None
    return UpOptions(backend=backend, resource=values['resource'],
                     params_file=values['params'] or None, record=values['record'] or None,
                     sim_time=bool(flag('sim_time')), real_time_factor=real_time_factor,
                     map_file=values['map'], closed_loop=flag('closed_loop'), model_file=values['model'])


def node_actions(specs: list[NodeSpec]) -> list:
    """launch_ros actions for the planned nodes, with lifecycle activation."""
    import lifecycle_msgs.msg
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.events import matches_action
    from launch_ros.actions import LifecycleNode, Node
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState

    actions = []
    for spec in specs:
        common = dict(package=spec.package, executable=spec.executable, name=spec.name,
                      namespace='', output='screen',
                      parameters=[*spec.params_files, dict(spec.parameters)])
        if not spec.lifecycle:
            actions.append(Node(**common))
            continue
        node = LifecycleNode(**common)
        actions.append(node)
        actions.append(RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, goal_state='inactive',
            entities=[EmitEvent(event=ChangeState(
                lifecycle_node_matcher=matches_action(node),
                transition_id=lifecycle_msgs.msg.Transition.TRANSITION_ACTIVATE))])))
        actions.append(EmitEvent(event=ChangeState(
            lifecycle_node_matcher=matches_action(node),
            transition_id=lifecycle_msgs.msg.Transition.TRANSITION_CONFIGURE)))
    return actions


def generate(backend: str):
    """A LaunchDescription for `backend` with the arguments of LAUNCH_ARGUMENTS."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration

    def create(context):
        values = {name: LaunchConfiguration(name).perform(context) for name in LAUNCH_ARGUMENTS}
        return node_actions(plan(options_from_arguments(backend, values), config_directory()))

    arguments = [DeclareLaunchArgument(name, default_value=default, description=text)
                 for name, (default, text) in LAUNCH_ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=create)])
