"""Parameter spec tables: validation, --help, doc rows and retired names (no ROS needed)."""
import argparse

import pytest

from capsubot_common.parameters import (
    BOOL,
    DOUBLE,
    INTEGER,
    STRING,
    STRING_ARRAY,
    ParameterError,
    ParameterSpec,
    ParameterTable,
    RetiredName,
    add_retired_option,
    help_text,
    markdown_table,
)

TIMEOUT = ParameterSpec('command_timeout', DOUBLE, 0.5, 's', 'watchdog', range=(0.02, 10.0))
CHANNEL = ParameterSpec('channel', INTEGER, 1, '', 'output', range=(1, 4), read_only=True)
BACKEND = ParameterSpec('backend', STRING, 'sim', '', 'where', choices=('sim', 'scpi'))


@pytest.mark.parametrize('spec, value, problem', [
    (TIMEOUT, 0.5, ''),
    (TIMEOUT, 0.02, ''),
    (TIMEOUT, 10.0 * (1 + 1e-9), ''),  # rclpy's tolerance on the edge
    (TIMEOUT, 10.5, 'parameter command_timeout = 10.5: must be a double in 0.02 .. 10 s'),
    (TIMEOUT, float('nan'), 'parameter command_timeout = nan: must be a double in 0.02 .. 10 s'),
    (TIMEOUT, 1, 'must be a double in 0.02 .. 10 s (write 1.0: a double needs a decimal point)'),
    (TIMEOUT, True, 'parameter command_timeout = True: must be a double'),
    (CHANNEL, 4, ''),
    (CHANNEL, 5, 'parameter channel = 5: must be an integer in 1 .. 4'),
    (CHANNEL, 2.0, 'parameter channel = 2.0: must be an integer in 1 .. 4'),
    (BACKEND, 'scpi', ''),
    (BACKEND, 'ssh', "parameter backend = 'ssh': must be one of sim, scpi"),
    (ParameterSpec('topics', STRING_ARRAY, [], '', 'topics'), ['/a'], ''),
    (ParameterSpec('topics', STRING_ARRAY, [], '', 'topics'), [1], 'must be a list of strings'),
    (ParameterSpec('loop', BOOL, False, '', 'again'), 0, 'must be true or false'),
])
def test_values_are_checked_for_type_range_and_choices(spec, value, problem):
    if problem:
        assert problem in spec.problem(value)
    else:
        assert spec.problem(value) == ''


def test_a_spec_refuses_an_inconsistent_declaration():
    with pytest.raises(ValueError, match='the default of parameter x = 20.0'):
        ParameterSpec('x', DOUBLE, 20.0, 's', 'x', range=(0.0, 1.0))
    with pytest.raises(ValueError, match='only numbers have a range'):
        ParameterSpec('x', STRING, 'a', '', 'x', range=(0.0, 1.0))
    with pytest.raises(ValueError, match='only strings have choices'):
        ParameterSpec('x', DOUBLE, 1.0, '', 'x', choices=('a',))
    with pytest.raises(ValueError, match='declared twice'):
        ParameterTable('n', 'p', (TIMEOUT, TIMEOUT))
    with pytest.raises(ValueError, match='retired'):
        ParameterTable('n', 'p', (TIMEOUT,), retired=(RetiredName('command_timeout', 'x'),))
    with pytest.raises(ValueError, match='default_from'):
        ParameterTable('n', 'p', (ParameterSpec('model.M', DOUBLE, 0.1, 'kg', 'm',
                                                default_from='model_file'),))


def test_a_table_checks_values_and_names_the_field():
    table = ParameterTable('driver_node', 'capsubot_driver', (TIMEOUT, CHANNEL, BACKEND))
    table.check({'command_timeout': 1.0, 'use_sim_time': True})  # other names are not its own
    with pytest.raises(ParameterError, match=r'command_timeout = 0.0: .*; .*backend'):
        table.check({'command_timeout': 0.0, 'backend': 'x'})
    assert table.defaults() == {'command_timeout': 0.5, 'channel': 1, 'backend': 'sim'}


def test_help_lists_every_parameter_with_type_default_unit_range_and_description():
    model = ParameterSpec('model.M', DOUBLE, 0.193, 'kg', 'mass of the housing',
                          range=(1e-4, 100.0), default_from='model_file')
    source = ParameterSpec('model_file', STRING, '', '', 'model file')
    table = ParameterTable('sim_node', 'capsubot_sim', (source, TIMEOUT, CHANNEL, BACKEND, model),
                           retired=(RetiredName('cmd_timeout', 'command_timeout'),))
    text = table.help_text('Simulates the robot.')
    assert text.startswith('usage: sim_node [--help] [--ros-args')
    assert 'Simulates the robot.' in text
    assert '  command_timeout (0.5): double [s], 0.02 .. 10\n      watchdog\n' in text
    assert '  channel (1): integer, 1 .. 4, read-only\n' in text
    assert "  backend ('sim'): string, one of sim, scpi\n" in text
    assert '  model.M (from model_file, else 0.193): double [kg], 0.0001 .. 100\n' in text
    assert 'renamed parameters (the old names are refused): cmd_timeout -> command_timeout' in text
    assert help_text('tool', 'Does.').count('parameters (') == 0


def test_doc_rows_and_markdown_have_every_column():
    table = ParameterTable('driver_node', 'capsubot_driver', (TIMEOUT, CHANNEL),
                           retired=(RetiredName('cmd_timeout', 'command_timeout'),))
    assert table.doc_rows()[1] == {'name': 'channel', 'type': 'integer', 'default': '1',
                                   'unit': '', 'range': '1 .. 4', 'read_only': 'yes',
                                   'description': 'output'}
    text = markdown_table(table)
    assert '| `command_timeout` | double | `0.5` | s | 0.02 .. 10 | no | watchdog |' in text
    assert '`cmd_timeout` -> `command_timeout`' in text


def test_the_descriptor_text_carries_the_unit_and_the_default_source():
    assert TIMEOUT.ros_description() == '[s] watchdog'
    model = ParameterSpec('model.M', DOUBLE, 0.193, 'kg', 'mass', default_from='model_file')
    assert model.ros_description() == '[kg] mass (default from model_file)'


def test_a_retired_option_ends_the_command_with_the_new_name():
    parser = argparse.ArgumentParser(prog='capsubot play')
    parser.add_argument('--playback-rate', type=float, default=1.0)
    add_retired_option(parser, RetiredName('--rate', '--playback-rate', 'a speed factor'))
    assert parser.parse_args(['--playback-rate', '2']).playback_rate == 2.0
    with pytest.raises(SystemExit) as ended:
        parser.parse_args(['--rate', '2'])
    assert ended.value.code == 2
    assert '--rate' not in parser.format_help()
