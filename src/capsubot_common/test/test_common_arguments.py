"""The shared argparse helpers: errors that name the allowed range, and one command group that
several packages add actions to."""
import argparse

import pytest

from capsubot_common.arguments import available_cores, bounded_float, command_group, positive_int


def parse(argument_type, text):
    parser = argparse.ArgumentParser(prog='capsubot', exit_on_error=False)
    parser.add_argument('--value', type=argument_type)
    return parser.parse_args(['--value', text]).value


@pytest.mark.parametrize('argument_type, text, message', [
    (bounded_float(0.0, unit='s'), '0', 'must be finite and > 0 s'),
    (bounded_float(0.0, unit='s'), 'inf', 'must be finite and > 0 s'),
    (bounded_float(0.0, low_inclusive=True, unit='V'), '-1', 'must be finite and >= 0 V'),
    (bounded_float(0.0, 1.0), '1', 'must lie in the open interval (0, 1)'),
    (bounded_float(0.0, 1.0, low_inclusive=True), 'nan', 'half-open interval [0, 1)'),
    (bounded_float(0.0), 'ten', "expected a number, got 'ten'"),
    (positive_int, '0', "must be an integer >= 1, got '0'"),
    (positive_int, '1.5', "expected an integer >= 1, got '1.5'"),
])
def test_bad_values_are_refused_naming_the_range(argument_type, text, message):
    with pytest.raises(argparse.ArgumentError, match=r'argument --value: .*' + message.replace('(', r'\(')
                       .replace(')', r'\)').replace('[', r'\[')):
        parse(argument_type, text)


def test_good_values_pass():
    assert parse(bounded_float(0.0, 1.0), '0.25') == 0.25
    assert parse(bounded_float(0.0, low_inclusive=True), '0') == 0.0
    assert parse(positive_int, '3') == 3
    assert available_cores() >= 1


def test_packages_add_actions_to_one_command_group():
    parser = argparse.ArgumentParser(prog='capsubot')
    subparsers = parser.add_subparsers(dest='command', required=True)
    first = command_group(subparsers, 'map', help='the map')
    first.add_parser('show').set_defaults(action='show')
    second = command_group(subparsers, 'map')
    second.add_parser('build').set_defaults(action='build')
    assert second is first and list(subparsers.choices) == ['map']
    assert parser.parse_args(['map', 'show']).action == 'show'
    assert parser.parse_args(['map', 'build']).action == 'build'
    with pytest.raises(SystemExit):
        parser.parse_args(['map'])  # an action is required
