"""What the command line gives a node, and the checks on it shared by the nodes (no ROS needed)."""
import pytest

from capsubot_common.node_args import (
    check_given_values,
    check_parameter_files,
    check_unknown_names,
    given_parameters,
    section_matches,
    split_ros_arguments,
    wants_help,
)
from capsubot_common.parameters import DOUBLE, STRING, ParameterError, ParameterSpec, ParameterTable, RetiredName

TABLE = ParameterTable('driver_node', 'capsubot_driver', (
    ParameterSpec('max_voltage', DOUBLE, 20.0, 'V', 'limit', range=(0.001, 1000.0)),
    ParameterSpec('command_timeout', DOUBLE, 0.5, 's', 'watchdog', range=(0.02, 10.0)),
    ParameterSpec('backend', STRING, 'sim', '', 'where the output goes', choices=('sim', 'scpi')),
), retired=(RetiredName('cmd_timeout', 'command_timeout'),))


@pytest.mark.parametrize('section, fqn, expected', [
    ('driver_node', '/driver_node', True),
    ('/driver_node', '/driver_node', True),
    ('/**', '/driver_node', True),
    ('/**', '/lab/driver_node', True),
    ('/**/driver_node', '/driver_node', True),
    ('/**/driver_node', '/lab/rig/driver_node', True),
    ('/*/driver_node', '/lab/driver_node', True),
    ('/*/driver_node', '/driver_node', False),
    ('driver', '/driver_node', False),
    ('/lab/driver_node', '/driver_node', False),
    ('sim_node', '/driver_node', False),
])
def test_sections_match_as_rcl_matches_them(section, fqn, expected):
    assert section_matches(section, fqn) is expected


def test_ros_arguments_are_split_from_the_rest():
    argv = ['driver_node', '--help', '--ros-args', '-p', 'a:=1', '--params-file', 'x.yaml',
            '-r', '__node:=d', '--', 'extra', '--ros-args', '--params-file', 'y.yaml']
    plain, ros = split_ros_arguments(argv)
    assert plain == ['--help', 'extra']
    assert ros == ['-p', 'a:=1', '--params-file', 'x.yaml', '-r', '__node:=d', '--params-file',
                   'y.yaml']
    assert wants_help(argv)
    assert not wants_help(['driver_node', '--ros-args', '-p', 'x:=--help'])


def test_a_file_without_a_section_for_the_node_is_refused(tmp_path):
    typo = tmp_path / 'typo.yaml'
    typo.write_text('driver:\n  ros__parameters:\n    max_voltage: 5.0\n')
    with pytest.raises(ParameterError, match=r'no section for node /driver_node.*driver'):
        check_parameter_files('/driver_node', [str(typo)])
    good = tmp_path / 'good.yaml'
    good.write_text('/**:\n  ros__parameters:\n    use_sim_time: false\n')
    check_parameter_files('/driver_node', [str(good)])


@pytest.mark.parametrize('content, message', [
    ('[1, 2]', 'expected sections'),
    ('a: [', 'not valid YAML'),
])
def test_malformed_files_are_refused_with_the_reason(tmp_path, content, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    with pytest.raises(ParameterError, match=message):
        check_parameter_files('/n', [str(path)])
    with pytest.raises(ParameterError, match='cannot be read'):
        check_parameter_files('/n', [str(tmp_path / 'missing.yaml')])


def write(path, text):
    path.write_text(text)
    return str(path)


def test_given_parameters_come_from_matching_sections_and_overrides_in_order(tmp_path):
    first = write(tmp_path / 'a.yaml', '/**:\n  ros__parameters:\n    use_sim_time: true\n'
                  '    max_voltage: 5.0\n/lab/driver_node:\n  ros__parameters:\n    backend: scpi\n'
                  'sim_node:\n  ros__parameters:\n    step: 0.002\n')
    second = write(tmp_path / 'b.yaml', '/**/driver_node:\n  ros__parameters:\n'
                   '    model:\n      M: 0.2\n    max_voltage: 6.0\n')
    argv = ['driver_node', '--ros-args', '--params-file', first, '--params-file', second,
            '-p', 'max_voltage:=7.0', '-p', 'sim_node:step:=0.003', '-p', 'driver_node:channel:=2']
    given = given_parameters(argv, '/driver_node')
    assert {name: item.value for name, item in given.items()} == {
        'use_sim_time': True, 'max_voltage': 7.0, 'model.M': 0.2, 'channel': 2}
    assert given['max_voltage'].source == '-p max_voltage:=7.0'
    assert given['model.M'].source == f'parameter file {second} (section /**/driver_node)'
    assert given_parameters(argv, '/lab/driver_node')['backend'].value == 'scpi'
    with pytest.raises(ParameterError, match='no section for node /sim_node'):
        given_parameters(['sim_node', '--ros-args', '--params-file', second], '/sim_node')


def test_a_retired_name_is_refused_with_the_new_one_and_where_it_was_written(tmp_path):
    path = write(tmp_path / 'old.yaml', 'driver_node:\n  ros__parameters:\n    cmd_timeout: 0.3\n')
    given = given_parameters(['driver_node', '--ros-args', '--params-file', path], '/driver_node')
    with pytest.raises(ParameterError) as refused:
        check_given_values(TABLE, given)
    assert str(refused.value) == (
        f"parameter 'cmd_timeout' was renamed 'command_timeout': write command_timeout in "
        f'parameter file {path} (section driver_node); nothing was started')


@pytest.mark.parametrize('override, message', [
    ('command_timeout:=20.0', 'parameter command_timeout = 20.0: must be a double in 0.02 .. 10 s '
                              '(from -p command_timeout:=20.0)'),
    ('max_voltage:=5', 'parameter max_voltage = 5: must be a double in 0.001 .. 1000 V (write 5.0'),
    ('backend:=ssh', "parameter backend = 'ssh': must be one of sim, scpi"),
])
def test_a_value_the_table_refuses_is_named_with_what_it_allows(override, message):
    given = given_parameters(['driver_node', '--ros-args', '-p', override], '/driver_node')
    with pytest.raises(ParameterError, match='nothing was started') as refused:
        check_given_values(TABLE, given)
    assert message in str(refused.value)


def test_values_rcl_reads_as_numbers_pass_though_pyyaml_reads_text():
    argv = ['driver_node', '--ros-args', '-p', 'max_voltage:=1e1']
    given = given_parameters(argv, '/driver_node')
    check_given_values(TABLE, given)  # rcl: 10.0, PyYAML 1.1: the text '1e1'


def test_unknown_names_are_refused_with_close_matches():
    with pytest.raises(ParameterError, match=r'max_volts \(did you mean max_voltage\?\)'):
        check_unknown_names('/driver_node', ['max_volts', 'use_sim_time'],
                            ['max_voltage', 'max_current', 'use_sim_time'])
    check_unknown_names('/driver_node', ['max_voltage'], ['max_voltage'])


def test_a_second_sigint_during_interpreter_exit_does_not_kill_the_process():
    import subprocess
    import sys
    script = ('import os, signal, sys, time\n'
              'from capsubot_common.signals import ignore_stop_signals\n'
              'signal.signal(signal.SIGINT, lambda *a: None)\n'
              'ignore_stop_signals()\n'
              'class Slow:\n'
              '    def __del__(self):\n'
              '        os.kill(os.getpid(), signal.SIGINT); time.sleep(0.2)\n'
              'keep = Slow()\n'
              'sys.exit(0)\n')
    result = subprocess.run([sys.executable, '-c', script], timeout=30)
    assert result.returncode == 0
