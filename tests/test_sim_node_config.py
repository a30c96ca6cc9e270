"""capsubot_bringup/config/sim.yaml: the documented defaults of every sim_node parameter, and loadable."""
import pathlib

import yaml
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python

from capsubot_sim.model import ModelParams, save_model_file
from capsubot_sim.sim_parameters import PARAMETERS
from support.processes import NodeProcess
from test_sim_node_helpers import SimLink, pwm, schedule_msg

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'src' / 'capsubot_bringup' / 'config' / 'sim.yaml'


def config_values() -> dict:
    return yaml.safe_load(CONFIG.read_text())['/**/sim_node']['ros__parameters']


def test_the_file_lists_every_parameter_with_its_default_and_type():
    values = config_values()
    assert set(values) == {spec.name for spec in PARAMETERS if not spec.default_from}
    for name, value in values.items():
        default = PARAMETERS[name].default
        assert value == default and type(value) is type(default), name
    # The model.* parameters are left out so that a model_file is not overridden: the node's
    # own defaults are Table 1 and the ideal solenoid.
    assert values['model_file'] == '' and not any(name.startswith('model.') for name in values)
    assert 'model' not in values


def test_the_node_starts_from_the_file_and_gets_the_schedule_sent_before(ros_client, tmp_path):
    link = SimLink(ros_client)
    link.schedules.publish(schedule_msg(pwm(60, 42), start_ns=0, sequence=7))  # transient local
    sim = NodeProcess.node('capsubot_sim', 'sim_node', tmp_path, params_file=CONFIG).start()
    try:
        status = link.wait_diagnostics(lambda d: d['active_sequence'] == '7', what='the earlier schedule')
        assert status['mode'] == 'real_time' and status['late'] == '1'  # its start time had passed
        reply = link.call(GetParameters, 'get_parameters', GetParameters.Request(names=['model.c', 'tracking_rate']))
        assert [parameter_value_to_python(v) for v in reply.values] == [256.23, 240.0]
    finally:
        assert sim.stop() == 0


def test_simulated_time_parameters_on_the_wall_clock_are_refused_with_a_reason():
    import subprocess

    from support.processes import executable, ros_args
    result = subprocess.run([str(executable('capsubot_sim', 'sim_node')),
                             *ros_args({'publish_clock': False, 'end_time': 5.0})],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2  # the one exit code of refused parameters
    assert 'end_time apply only with publish_clock true' in result.stderr


MODEL_NAMES = ['model.mu', 'model.coil_time_constant', 'model.force_gradient', 'model.F0', 'model.M']


def test_a_model_file_gives_the_model_parameters_and_explicit_ones_override_it(ros_client, tmp_path):
    path = save_model_file(tmp_path / 'robot.yaml',
                           ModelParams(mu=0.31, coil_time_constant=0.002, force_gradient=15.0, F0=1.4))
    link = SimLink(ros_client)
    sim = NodeProcess.node('capsubot_sim', 'sim_node', tmp_path, params_file=CONFIG,
                           parameters={'model_file': str(path), 'model.F0': 1.5}).start()
    try:
        link.wait_diagnostics(lambda d: True, what='the simulator running')
        reply = link.call(GetParameters, 'get_parameters', GetParameters.Request(names=MODEL_NAMES))
        assert [parameter_value_to_python(v) for v in reply.values] == [0.31, 0.002, 15.0, 1.5, 0.193]
    finally:
        assert sim.stop() == 0
    assert 'overriding the file: model.F0 = 1.5 (file: 1.4)' in sim.output()


def test_a_bad_model_file_stops_the_node_with_the_field_named(tmp_path):
    import subprocess

    from support.processes import executable, ros_args
    bad = tmp_path / 'bad.yaml'
    bad.write_text('model:\n  mu: -0.2\n')
    result = subprocess.run([str(executable('capsubot_sim', 'sim_node')),
                             *ros_args({'model_file': str(bad)})],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert f'{bad}: model.mu must be finite and >= 0' in result.stderr
