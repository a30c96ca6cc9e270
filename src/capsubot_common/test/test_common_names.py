import pytest

from capsubot_common import names


@pytest.mark.parametrize('given, expected', [('', '/'), ('/', '/'), ('/a', '/a'),
                                             ('/rail_1/robot2', '/rail_1/robot2'), (' /b ', '/b')])
def test_valid_namespaces_are_kept(given, expected):
    assert names.check_namespace(given) == expected


@pytest.mark.parametrize('given, rule', [('a', "start with '/'"), ('/a/', "end with '/'"),
                                         ('/a//b', "'//'"), ('/1a', 'start with a digit'),
                                         ('/a-b', "letters, digits and '_'"), ('/~', 'letters'),
                                         ('/' + 'x' * 300, 'longer')])
def test_invalid_namespaces_are_refused_naming_the_option(given, rule):
    with pytest.raises(ValueError, match='--namespace') as error:
        names.check_namespace(given)
    assert rule in str(error.value)


def test_relative_names_resolve_to_todays_names_in_the_root_namespace():
    assert names.qualify(names.CMD_VEL) == '/cmd_vel'
    assert names.qualify(names.PWM, '/') == '/capsubot/pwm'
    assert names.qualify(names.TRACKING, '/a') == '/a/capsubot/tracking'
    assert names.qualify(names.CLOCK, '/a') == '/clock'  # global names stay global
    assert names.qualify(names.DIAGNOSTICS, '/a/b') == '/diagnostics'


def test_namespace_helpers():
    assert names.namespace_of('/a/sim_node') == '/a' and names.namespace_of('/sim_node') == '/'
    assert names.is_relative_name('/a/cmd_vel', 'cmd_vel') and names.is_relative_name('/cmd_vel', 'cmd_vel')
    assert not names.is_relative_name('/a/my_cmd_vel', 'cmd_vel')
    assert names.in_namespace('/a/capsubot/state', '/a') and not names.in_namespace('/ab/x', '/a')
    assert names.in_namespace('/anything', '/')
