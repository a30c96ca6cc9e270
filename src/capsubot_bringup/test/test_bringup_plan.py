"""The node plan shared by `capsubot up` and the launch files."""
import pathlib

import pytest

from capsubot_bringup.plan import UpOptions, plan, ros_arguments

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


def test_scpi_plan_has_no_simulator_and_passes_the_resource():
    specs = plan(UpOptions(backend='scpi', resource='TCPIP::127.0.0.1::5025::SOCKET'), CONFIG)
    assert names(specs) == ['controller_node', 'driver_node']
    assert specs[1].parameters['backend'] == 'scpi'
    assert specs[1].parameters['resource'] == 'TCPIP::127.0.0.1::5025::SOCKET'


def test_user_params_file_comes_after_the_node_defaults(tmp_path):
    user = tmp_path / 'mine.yaml'
    specs = plan(UpOptions(params_file=str(user)), CONFIG)
    for spec in specs:
        assert spec.params_files[0].startswith('/cfg/')
        assert spec.params_files[-1] == str(user)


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
