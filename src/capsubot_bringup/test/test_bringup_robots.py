"""`capsubot up --robots FILE`: the robots file (no processes started)."""
import argparse

import pytest

from capsubot_bringup.robots import load_robots

SUPPLY = 'TCPIP::192.0.2.10::5025::SOCKET'


def _file(tmp_path, text):
    path = tmp_path / 'robots.yaml'
    path.write_text(text)
    return str(path)


def test_robots_on_one_supply_share_it_channel_by_channel(tmp_path):
    path = _file(tmp_path, f"""
robots:
  - {{namespace: /rail1, backend: scpi, resource: "{SUPPLY}", channel: 1, model: m1.yaml, record: runs/r1}}
  - {{namespace: /rail2, backend: scpi, resource: "{SUPPLY}", channel: 2}}
  - {{namespace: /bench, backend: scpi, resource: "TCPIP::192.0.2.11::5025::SOCKET"}}
""")
    rail1, rail2, bench = load_robots(path)
    assert (rail1.name, rail1.options.namespace, rail1.options.channel) == ('rail1', '/rail1', 1)
    assert rail1.options.shared_instrument and rail2.options.shared_instrument
    assert not bench.options.shared_instrument, 'alone on its supply'
    assert rail1.options.model_file == str(tmp_path / 'm1.yaml'), 'relative to the file'
    args = rail1.arguments()
    assert args[:5] == ['up', '--namespace', '/rail1', '--backend', 'scpi']
    for flag in ('--shared-instrument', '--channel', '--record', '--model', '--resource'):
        assert flag in args
    assert args[args.index('--channel') + 1] == '1'


def test_in_simulated_time_the_first_robot_owns_the_clock(tmp_path):
    path = _file(tmp_path, '- {namespace: /a}\n- {namespace: /b}\n- {namespace: /c}\n')
    robots = load_robots(path, argparse.Namespace(sim_time=True, real_time_factor=2.0))
    assert [r.options.follow_clock for r in robots] == [False, True, True]
    assert '--follow-clock' not in robots[0].arguments()
    assert robots[1].arguments()[-4:] == ['--sim-time', '--real-time-factor', '2.0', '--follow-clock']


@pytest.mark.parametrize('text, problem', [
    ('- {namespace: /a}\n- {namespace: /a}\n', r"\['/a'\] given more than once"),
    ('- {namespace: a}\n', "robot 1 .a.: namespace 'a' is not a valid ROS namespace"),
    ('- {namespace: /a, colour: red}\n', r"unknown key\(s\) \['colour'\]"),
    ('- {backend: sim}\n', 'robot 1: expected a mapping with "namespace:"'),
    ('- {namespace: /a, backend: scpi}\n', 'resource'),
    ('- {namespace: /a, channel: 2}\n', 'only the scpi backend'),
    (f'- {{namespace: /a, backend: scpi, resource: "{SUPPLY}", channel: 1}}\n'
     f'- {{namespace: /b, backend: scpi, resource: "{SUPPLY}", channel: 1}}\n', 'channel of its own'),
    ('- {namespace: /a, record: x}\n- {namespace: /b, record: x}\n', 'same bag'),
    ('[]\n', 'expected a list of robots'),
    ('- {namespace: /a, closed_loop: maybe}\n', 'closed_loop must be true or false'),
])
def test_a_wrong_robots_file_is_refused_naming_the_robot_and_the_key(tmp_path, text, problem):
    with pytest.raises(ValueError, match=problem):
        load_robots(_file(tmp_path, text))


def test_suite_options_beside_robots_are_refused(tmp_path):
    path = _file(tmp_path, '- {namespace: /a}\n')
    with pytest.raises(ValueError, match='--record apply to one suite'):
        load_robots(path, argparse.Namespace(sim_time=False, real_time_factor=1.0, record='bag'))
