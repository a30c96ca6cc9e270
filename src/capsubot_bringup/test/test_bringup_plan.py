"""The node plan shared by `capsubot up` and the launch files."""
import pathlib

import pytest

from capsubot_bringup.plan import UpOptions, plan, resolved_parameters, ros_arguments

CONFIG = pathlib.Path('/cfg')


def names(specs):
    return [s.name for s in specs]


def test_sim_plan_starts_recorder_then_controller_before_the_simulator_runs():
    specs = plan(UpOptions(sim_time=True, real_time_factor=0.0, record='bag'), CONFIG)
    assert names(specs) == ['recorder', 'controller_node', 'sim_node', 'driver_node']
    recorder, controller, sim, driver = specs
    assert sim.parameters == {'publish_clock': True, 'real_time_factor': 0.0}
    for spec in (recorder, controller, driver):
        assert spec.parameters['use_sim_time'] is True
    assert driver.lifecycle and driver.parameters['autostart'] is False
    assert driver.parameters['schedule_lead_time'] == 0.1
    assert recorder.parameters['output'] == str(pathlib.Path('bag').resolve())
    assert driver.parameters['command_timeout'] == 10.0  # as fast as possible


@pytest.mark.parametrize('factor, timeout', [(0.5, 0.5), (1.0, 1.0), (2.0, 2.0), (50.0, 10.0)])
def test_in_simulated_time_the_command_watchdog_gets_a_second_of_wall_time(factor, timeout):
    [driver] = [s for s in plan(UpOptions(sim_time=True, real_time_factor=factor), CONFIG)
                if s.name == 'driver_node']
    assert driver.parameters['command_timeout'] == timeout
    [real_time] = [s for s in plan(UpOptions(), CONFIG) if s.name == 'driver_node']
    assert 'command_timeout' not in real_time.parameters


@pytest.mark.parametrize('factor, lead', [(0.0, 0.1), (1.0, 0.1), (2.0, 0.1), (4.0, 0.2), (50.0, 0.5)])
def test_in_simulated_time_schedules_are_planned_50_wall_ms_ahead(factor, lead):
    [driver] = [s for s in plan(UpOptions(sim_time=True, real_time_factor=factor), CONFIG)
                if s.name == 'driver_node']
    assert driver.parameters['schedule_lead_time'] == pytest.approx(lead)
    [real_time] = [s for s in plan(UpOptions(), CONFIG) if s.name == 'driver_node']
    assert 'schedule_lead_time' not in real_time.parameters  # the driver's own 30 ms


@pytest.mark.parametrize('factor, timeout', [(0.0, 20.0), (0.25, 1.0), (2.0, 4.0), (50.0, 20.0)])
def test_in_simulated_time_the_controller_waits_two_wall_seconds_for_cmd_vel(factor, timeout):
    [controller] = [s for s in plan(UpOptions(sim_time=True, real_time_factor=factor), CONFIG)
                    if s.name == 'controller_node']
    assert controller.parameters['command_timeout'] == timeout
    [real_time] = [s for s in plan(UpOptions(), CONFIG) if s.name == 'controller_node']
    assert 'command_timeout' not in real_time.parameters


def test_scpi_plan_has_no_simulator_and_passes_the_resource():
    specs = plan(UpOptions(backend='scpi', resource='TCPIP::127.0.0.1::5025::SOCKET'), CONFIG)
    assert names(specs) == ['controller_node', 'driver_node']
    assert specs[1].parameters['backend'] == 'scpi'
    assert specs[1].parameters['resource'] == 'TCPIP::127.0.0.1::5025::SOCKET'


def test_user_params_file_comes_after_the_node_defaults(tmp_path):
    user = tmp_path / 'mine.yaml'
    user.write_text('/**:\n  ros__parameters:\n    use_sim_time: false\n')
    specs = plan(UpOptions(params_file=str(user)), CONFIG)
    for spec in specs:
        assert spec.params_files[0].startswith('/cfg/')
        assert spec.params_files[-1] == str(user)


def test_user_params_file_goes_only_to_the_nodes_it_has_a_section_for(tmp_path):
    user = tmp_path / 'mine.yaml'
    user.write_text('driver_node:\n  ros__parameters:\n    max_voltage: 5.0\n')
    specs = plan(UpOptions(params_file=str(user)), CONFIG)
    assert {s.name: str(user) in s.params_files for s in specs} == {
        'controller_node': False, 'sim_node': False, 'driver_node': True}


@pytest.mark.parametrize('content, message', [
    ('driver:\n  ros__parameters:\n    max_voltage: 5.0\n', 'section "driver" of .* is for no node'),
    ('', 'has no node sections'),
    ('- a\n', 'expected sections'),
])
def test_a_params_file_with_a_wrong_section_is_refused(tmp_path, content, message):
    user = tmp_path / 'mine.yaml'
    user.write_text(content)
    with pytest.raises(ValueError, match=message):
        plan(UpOptions(params_file=str(user)), CONFIG)


def test_a_missing_params_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match='does not exist'):
        plan(UpOptions(params_file=str(tmp_path / 'nope.yaml')), CONFIG)


def test_resolved_parameters_merge_files_sections_and_overrides(tmp_path):
    base, user = tmp_path / 'driver.yaml', tmp_path / 'mine.yaml'
    base.write_text('driver_node:\n  ros__parameters:\n    resource: A\n    channel: 1\n')
    user.write_text('/**:\n  ros__parameters:\n    channel: 2\n'
                    'driver_node:\n  ros__parameters:\n    visa_timeout: 0.2\n'
                    'sim_node:\n  ros__parameters:\n    channel: 9\n')
    [spec] = [s for s in plan(UpOptions(params_file=str(user), backend='scpi', resource='B'), tmp_path)
              if s.name == 'driver_node']
    assert spec.params_files == (str(base), str(user))
    values = resolved_parameters(spec)
    assert values['resource'] == 'B' and values['channel'] == 2 and values['visa_timeout'] == 0.2


@pytest.mark.parametrize('options, field', [
    (dict(backend='serial'), 'backend'),
    (dict(backend='scpi'), 'resource'),
    (dict(backend='scpi', resource='ASRL1::INSTR', sim_time=True), 'sim_time'),
    (dict(sim_time=True, real_time_factor=-1.0), 'real_time_factor'),
    (dict(sim_time=True, real_time_factor=float('nan')), 'real_time_factor'),
    (dict(real_time_factor=3.0), 'real_time_factor'),
])
def test_bad_options_are_rejected_naming_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        UpOptions(**options)


def test_ros_arguments_render_booleans_and_floats_for_the_command_line():
    spec = plan(UpOptions(sim_time=True, real_time_factor=5.0), CONFIG)[1]
    args = ros_arguments(spec)
    assert args[:3] == ['--ros-args', '-r', '__node:=sim_node']
    assert '--params-file' in args and '/cfg/sim.yaml' in args
    assert 'publish_clock:=true' in args and 'real_time_factor:=5.0' in args


def test_the_recorder_is_told_every_topic_of_the_suite_and_is_ready_when_subscribed_to_all():
    from capsubot_bag.recording import parse_declared_topics
    [recorder, *_] = plan(UpOptions(sim_time=True, record='bag'), CONFIG)
    declared = parse_declared_topics(recorder.parameters['declared_topics'])
    by_name = {d.name: d for d in declared}
    assert {'/cmd_vel', '/capsubot/pwm', '/capsubot/schedule', '/capsubot/supply_state',
            '/capsubot/controller_status', '/capsubot/state', '/capsubot/tracking', '/diagnostics',
            '/rosout', '/parameter_events', '/driver_node/transition_event', '/clock'} == set(by_name)
    assert recorder.ready_subscriptions == tuple(d.name for d in declared)
    assert (by_name['/capsubot/state'].reliability, by_name['/capsubot/schedule'].durability) == (
        'reliable', 'transient_local')
    assert by_name['/cmd_vel'].type == 'geometry_msgs/msg/Twist'
    [real_time] = [s for s in plan(UpOptions(record='bag'), CONFIG) if s.name == 'recorder']
    assert '/clock' not in real_time.ready_subscriptions and '/capsubot/state' in real_time.ready_subscriptions
    supply = plan(UpOptions(backend='scpi', resource='ASRL1::INSTR', record='bag'), CONFIG)[0]
    assert '/capsubot/state' not in supply.ready_subscriptions
    assert '/capsubot/tracking' in supply.ready_subscriptions, 'a tracker may publish it'
    [tracker] = [d for d in parse_declared_topics(supply.parameters['declared_topics'])
                 if d.name == '/capsubot/tracking']
    assert tracker.reliability == 'best_effort', 'served whatever a tracker offers'


def test_a_list_parameter_renders_as_a_yaml_sequence():
    import yaml
    [recorder, *_] = plan(UpOptions(record='bag'), CONFIG)
    args = ros_arguments(recorder)
    [item] = [a for a in args if a.startswith('declared_topics:=')]
    assert yaml.safe_load(item.split(':=', 1)[1]) == recorder.parameters['declared_topics']


def test_each_launch_file_declares_only_its_own_arguments():
    from capsubot_bringup.launch_description import ARGUMENTS
    assert 'resource' not in ARGUMENTS['sim'] and 'sim_time' in ARGUMENTS['sim']
    assert ARGUMENTS['scpi']['resource'][0] is None  # required: no default
    assert not {'sim_time', 'real_time_factor'} & set(ARGUMENTS['scpi'])


@pytest.mark.parametrize('backend, values, field', [
    ('sim', {'real_time_factor': '3'}, 'real_time_factor'),
    ('sim', {'closed_loop': 'maybe'}, 'closed_loop'),
    ('sim', {'real_time_factor': 'fast'}, 'real_time_factor'),
    ('scpi', {'resource': ''}, 'resource'),
])
def test_launch_arguments_are_checked_like_capsubot_up(backend, values, field):
    from capsubot_bringup.launch_description import ARGUMENTS, options_from_arguments
    arguments = {name: default or '' for name, (default, _) in ARGUMENTS[backend].items()}
    arguments.update(values)
    with pytest.raises(ValueError, match=field):
        options_from_arguments(backend, arguments)


def test_a_model_file_goes_to_the_controller_and_the_simulator(tmp_path):
    model = tmp_path / 'robot.yaml'
    specs = {spec.name: spec for spec in plan(UpOptions(model_file=str(model)), CONFIG)}
    assert specs['controller_node'].parameters['model_file'] == str(model.resolve())
    assert specs['sim_node'].parameters['model_file'] == str(model.resolve())
    assert 'model_file' not in specs['driver_node'].parameters
    supply = {spec.name: spec for spec in plan(UpOptions(backend='scpi', resource='TCPIP::h::5025::SOCKET',
                                                         model_file=str(model)), CONFIG)}
    assert 'sim_node' not in supply and supply['controller_node'].parameters['model_file'] == str(model.resolve())
    assert all('model_file' not in spec.parameters for spec in plan(UpOptions(), CONFIG))


def test_the_simulator_can_play_another_robot_than_the_controller_believes(tmp_path):
    believed, played = tmp_path / 'robot.yaml', tmp_path / 'prototype.yaml'
    specs = {spec.name: spec for spec in plan(UpOptions(model_file=str(believed), sim_model_file=str(played)),
                                              CONFIG)}
    assert specs['controller_node'].parameters['model_file'] == str(believed.resolve())
    assert specs['sim_node'].parameters['model_file'] == str(played.resolve())
    only_played = {spec.name: spec for spec in plan(UpOptions(sim_model_file=str(played)), CONFIG)}
    assert 'model_file' not in only_played['controller_node'].parameters
    with pytest.raises(ValueError, match='sim_model'):
        UpOptions(backend='scpi', resource='TCPIP::h::5025::SOCKET', sim_model_file=str(played))


def test_in_a_namespace_every_node_starts_under_it_and_the_recorder_keeps_to_its_robot():
    import re

    from capsubot_bag.recording import TopicSelection, parse_declared_topics
    specs = plan(UpOptions(sim_time=True, record='bag', namespace='/rail1'), CONFIG)
    for spec in specs:
        args = ros_arguments(spec)
        assert args[3:5] == ['-r', '__ns:=/rail1'] and spec.namespace == '/rail1'
        assert spec.fully_qualified_name == f'/rail1/{spec.name}'
    recorder, controller, sim, _ = specs
    assert controller.ready_subscriptions == ('/rail1/cmd_vel',)
    assert sim.ready_subscriptions == ('/rail1/capsubot/schedule',)
    declared = {d.name for d in parse_declared_topics(recorder.parameters['declared_topics'])}
    assert {'/rail1/cmd_vel', '/rail1/capsubot/pwm', '/rail1/capsubot/state', '/rail1/capsubot/tracking',
            '/rail1/driver_node/transition_event', '/clock', '/diagnostics', '/rosout',
            '/parameter_events'} <= declared
    assert not [n for n in declared if n.startswith('/capsubot') or n == '/cmd_vel']
    selection = TopicSelection(recorder.parameters['topics'], recorder.parameters['regex'])
    assert re.escape('/rail1') in recorder.parameters['regex']
    for topic in ('/rail1/cmd_vel', '/rail1/capsubot/state', '/clock', '/diagnostics', '/rosout'):
        assert selection.matches(topic), topic
    for topic in ('/rail2/cmd_vel', '/cmd_vel', '/rail10/capsubot/state', '/capsubot/state'):
        assert not selection.matches(topic), topic
    root = plan(UpOptions(record='bag'), CONFIG)
    assert all('__ns:=' not in ' '.join(ros_arguments(s)) for s in root)
    assert 'regex' not in root[0].parameters and 'topics' not in root[0].parameters, 'records all'


@pytest.mark.parametrize('namespace', ['rail1', '/rail1/', '/1rail', '/a b', '/a//b'])
def test_an_invalid_namespace_is_refused_naming_the_option(namespace):
    with pytest.raises(ValueError, match='namespace'):
        UpOptions(namespace=namespace)


def test_a_user_section_for_the_root_node_is_refused_in_a_namespace(tmp_path):
    user = tmp_path / 'mine.yaml'
    user.write_text('driver_node:\n  ros__parameters:\n    max_voltage: 5.0\n')
    with pytest.raises(ValueError, match=r'/\*\*/<node>'):
        plan(UpOptions(params_file=str(user), namespace='/a'), CONFIG)
    user.write_text('/**/driver_node:\n  ros__parameters:\n    max_voltage: 5.0\n')
    specs = {s.name: s for s in plan(UpOptions(params_file=str(user), namespace='/a'), CONFIG)}
    assert str(user) in specs['driver_node'].params_files
    assert str(user) not in specs['sim_node'].params_files
    # One file for the rails: each suite takes its own sections, another rail's are no typo.
    user.write_text('/a/driver_node:\n  ros__parameters:\n    channel: 1\n'
                    '/b/driver_node:\n  ros__parameters:\n    channel: 2\n')
    from capsubot_bringup.plan import config_directory
    specs = {s.name: s for s in plan(UpOptions(params_file=str(user), namespace='/b'),
                                     config_directory())}
    assert str(user) in specs['driver_node'].params_files
    assert resolved_parameters(specs['driver_node'])['channel'] == 2
    user.write_text('/b/driver:\n  ros__parameters:\n    channel: 2\n')
    with pytest.raises(ValueError, match='is for no node of the suite'):
        plan(UpOptions(params_file=str(user), namespace='/b'), CONFIG)


def test_the_installed_parameter_files_apply_in_any_namespace():
    from capsubot_bringup.plan import config_directory
    from capsubot_common.node_args import file_sections, section_matches
    for spec in plan(UpOptions(record='bag'), config_directory()):
        [section] = file_sections(spec.params_files[0])
        assert section_matches(section, f'/{spec.name}') and section_matches(section, f'/a/b/{spec.name}')


@pytest.mark.parametrize('pushed, argument, expected', [
    (None, '', '/'), (None, '/a', '/a'), (None, 'a', '/a'), ('/lab', '', '/lab'),
    ('/lab', 'rail1', '/lab/rail1'), ('lab', '/rail1', '/rail1')])
def test_the_launch_namespace_is_the_one_launch_ros_gives_the_nodes(pushed, argument, expected):
    from capsubot_bringup.launch_description import ARGUMENTS, effective_namespace, options_from_arguments
    assert effective_namespace(pushed, argument) == expected
    arguments = {name: default or '' for name, (default, _) in ARGUMENTS['sim'].items()}
    arguments['namespace'] = argument
    assert options_from_arguments('sim', arguments, pushed).namespace == expected


def test_a_suite_that_follows_the_clock_publishes_none():
    specs = {s.name: s for s in plan(UpOptions(sim_time=True, follow_clock=True, real_time_factor=4.0,
                                               namespace='/b', record='bag'), CONFIG)}
    assert specs['sim_node'].parameters == {'publish_clock': False, 'use_sim_time': True}
    assert specs['driver_node'].parameters['command_timeout'] == 4.0, "the owner's factor"
    assert specs['recorder'].parameters['use_sim_time'] is True
    with pytest.raises(ValueError, match='follow_clock'):
        UpOptions(follow_clock=True)
