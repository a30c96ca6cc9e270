"""Parameter-file and --help checks shared by the nodes (no ROS needed)."""
import types

import pytest

from capsubot_common.node_args import (ParameterFileError, check_node_parameters,
                                       check_parameter_files, help_text, parameter_files,
                                       section_matches, split_ros_arguments, wants_help)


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
    assert parameter_files(argv) == ['x.yaml', 'y.yaml']
    assert wants_help(argv)
    assert not wants_help(['driver_node', '--ros-args', '-p', 'x:=--help'])


def test_a_file_without_a_section_for_the_node_is_refused(tmp_path):
    typo = tmp_path / 'typo.yaml'
    typo.write_text('driver:\n  ros__parameters:\n    max_voltage: 5.0\n')
    with pytest.raises(ParameterFileError, match=r'no section for node /driver_node.*driver'):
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
    with pytest.raises(ParameterFileError, match=message):
        check_parameter_files('/n', [str(path)])
    with pytest.raises(ParameterFileError, match='cannot be read'):
        check_parameter_files('/n', [str(tmp_path / 'missing.yaml')])


def test_unknown_override_names_are_refused_with_close_matches():
    node = types.SimpleNamespace(
        _parameters={'max_voltage': 1, 'max_current': 2, 'use_sim_time': 3},
        _parameter_overrides={'max_volts': 5.0, 'use_sim_time': False},
        get_fully_qualified_name=lambda: '/driver_node')
    node.has_parameter = lambda name: name in node._parameters
    with pytest.raises(ParameterFileError, match=r'max_volts \(did you mean max_voltage'):
        check_node_parameters(node, argv=['driver_node'])
    node._parameter_overrides = {'max_voltage': 5.0}
    check_node_parameters(node, argv=['driver_node'])


def test_help_lists_the_parameters():
    text = help_text('driver_node', 'Drives the supply.', [('max_voltage', 20.0, 'V, limit')])
    assert text.startswith('usage: driver_node') and "max_voltage (20.0): V, limit" in text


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
