"""The launch files start the same nodes with the same parameters as `capsubot up`.

ros2 launch is not on PyPI, so where `launch` / `launch_ros` are missing the
test installs minimal stand-ins that record what the launch file builds; on a
machine with ROS 2 Jazzy the real packages are used.
"""
import importlib.util
import sys
import types

import pytest

from support.processes import ROOT

from capsubot_bringup.launch_description import LAUNCH_ARGUMENTS, options_from_arguments
from capsubot_bringup.plan import config_directory, plan


class Recorded:
    """Stand-in for a launch action/event: remembers its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def install_launch_stand_ins(monkeypatch):
    try:
        import launch  # noqa: F401
        import launch_ros  # noqa: F401
        return False
    except ImportError:
        pass

    def module(name, **attributes):
        mod = types.ModuleType(name)
        mod.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, mod)
        return mod

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context.launch_configurations[self.name]

    def kind(name):
        return type(name, (Recorded,), {})

    module('launch', LaunchDescription=kind('LaunchDescription'))
    module('launch.actions', DeclareLaunchArgument=kind('DeclareLaunchArgument'),
           OpaqueFunction=kind('OpaqueFunction'), EmitEvent=kind('EmitEvent'),
           RegisterEventHandler=kind('RegisterEventHandler'))
    module('launch.events', matches_action=lambda action: ('matches', action))
    module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
    module('launch_ros')
    module('launch_ros.actions', Node=kind('Node'), LifecycleNode=kind('LifecycleNode'))
    module('launch_ros.event_handlers', OnStateTransition=kind('OnStateTransition'))
    module('launch_ros.events')
    module('launch_ros.events.lifecycle', ChangeState=kind('ChangeState'))
    return True


def load_launch_file(name):
    path = ROOT / 'src' / 'capsubot_bringup' / 'launch' / name
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def launched_nodes(launch_file, values, monkeypatch):
    stand_ins = install_launch_stand_ins(monkeypatch)
    description = load_launch_file(launch_file).generate_launch_description()
    if stand_ins:
        entities = description.args[0]
        declared = {e.kwargs.get('name', e.args[0] if e.args else None)
                    for e in entities if type(e).__name__ == 'DeclareLaunchArgument'}
        opaque = [e for e in entities if type(e).__name__ == 'OpaqueFunction'][0]
        context = types.SimpleNamespace(launch_configurations=values)
        actions = opaque.kwargs['function'](context)
        nodes = [a.kwargs for a in actions if type(a).__name__ in ('Node', 'LifecycleNode')]
        lifecycle = [a.kwargs['name'] for a in actions if type(a).__name__ == 'LifecycleNode']
        return declared, nodes, lifecycle
    pytest.skip('real launch installed: covered by ros2 launch on that machine')


@pytest.mark.parametrize('launch_file, backend, overrides', [
    ('sim.launch.py', 'sim', {'sim_time': 'true', 'real_time_factor': '0', 'record': '/tmp/b'}),
    ('sim.launch.py', 'sim', {'closed_loop': 'true'}),
    ('sim.launch.py', 'sim', {'model': '/tmp/robot.yaml'}),
    ('supply.launch.py', 'scpi', {'resource': 'TCPIP::127.0.0.1::5025::SOCKET'}),
])
def test_launch_file_lists_the_nodes_and_parameters_of_capsubot_up(
        launch_file, backend, overrides, monkeypatch):
    values = {name: default for name, (default, _) in LAUNCH_ARGUMENTS.items()}
    values.update(overrides)
    declared, nodes, lifecycle = launched_nodes(launch_file, values, monkeypatch)
    assert declared == set(LAUNCH_ARGUMENTS)

    expected = plan(options_from_arguments(backend, values), config_directory())
    assert [n['name'] for n in nodes] == [s.name for s in expected]
    for node, spec in zip(nodes, expected):
        assert (node['package'], node['executable']) == (spec.package, spec.executable)
        assert node['parameters'] == [*spec.params_files, spec.parameters]
    assert lifecycle == ['driver_node']
    for path in expected[0].params_files:
        assert path.endswith('.yaml')


@pytest.mark.parametrize('overrides, field', [
    ({'sim_time': 'true'}, 'sim_time'),
    ({'real_time_factor': '3'}, 'real_time_factor'),
    ({'closed_loop': 'maybe'}, 'closed_loop'),
])
def test_launch_arguments_are_checked_like_capsubot_up(overrides, field):
    values = {name: default for name, (default, _) in LAUNCH_ARGUMENTS.items()}
    values.update({'resource': 'TCPIP::127.0.0.1::5025::SOCKET', **overrides})
    with pytest.raises(ValueError, match=field):
        options_from_arguments('scpi', values)
