"""The node plan shared by `capsubot up` and the launch files."""
import pathlib

import pytest

from capsubot_bringup.plan import UpOptions, plan, ros_arguments

CONFIG = pathlib.Path('/cfg')


def names(specs):
    return [s.name for s in specs]


def test_sim_plan_starts_recorder_first_and_all_nodes_follow_sim_time():
    specs = plan(UpOptions(sim_time=True, real_time_factor=0.0, record='bag'), CONFIG)
    assert names(specs) == ['recorder', 'sim_node', 'driver_node', 'controller_node']
    sim = specs[1]
    assert sim.parameters == {'publish_clock': True, 'real_time_factor': 0.0}
    for spec in (specs[0], specs[2], specs[3]):
        assert spec.parameters['use_sim_time'] is True
    assert specs[2].lifecycle and specs[2].parameters['autostart'] is False
    assert specs[2].parameters['schedule_lead_time'] == 0.1
    assert specs[0].parameters['output'] == str(pathlib.Path('bag').resolve())


def test_scpi_plan_has_no_simulator_and_passes_the_resource():
    specs = plan(UpOptions(backend='scpi', resource='TCPIP::127.0.0.1::5025::SOCKET'), CONFIG)
    assert names(specs) == ['driver_node', 'controller_node']
    assert specs[0].parameters['backend'] == 'scpi'
    assert specs[0].parameters['resource'] == 'TCPIP::127.0.0.1::5025::SOCKET'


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
    spec = plan(UpOptions(sim_time=True, real_time_factor=5.0), CONFIG)[0]
    args = ros_arguments(spec)
    assert args[:3] == ['--ros-args', '-r', '__node:=sim_node']
    assert '--params-file' in args and '/cfg/sim.yaml' in args
    assert 'publish_clock:=true' in args and 'real_time_factor:=5.0' in args


def test_a_model_file_goes_to_the_controller_and_the_simulator(tmp_path):
    model = tmp_path / 'robot.yaml'
    specs = {spec.name: spec for spec in plan(UpOptions(model_file=str(model)), CONFIG)}
    assert specs['controller_node'].parameters['model_file'] == str(model.resolve())
    assert specs['sim_node'].parameters['model_file'] == str(model.resolve())
    assert 'model_file' not in specs['driver_node'].parameters
    supply = {spec.name: spec for spec in plan(UpOptions(backend='scpi', resource='TCPIP::h::5025::SOCKET',
                                                         model_file=str(model)), CONFIG)}
    assert 'sim_node' not in supply and supply['controller_node'].parameters['model_file'] == str(model.resolve())
    assert 'model_file' not in plan(UpOptions(), CONFIG)[-1].parameters
