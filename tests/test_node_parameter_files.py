"""Every node refuses a parameter file it would otherwise silently half-ignore: an unknown
parameter name, or no section for the node; `capsubot up --params` refuses such a file
before starting anything."""
import subprocess

import pytest

from support.processes import INSTALL, NodeProcess

CAPSUBOT = str(INSTALL / 'capsubot_bringup' / 'lib' / 'capsubot_bringup' / 'capsubot')
NODES = [('capsubot_sim', 'sim_node', 'sim_node'), ('capsubot_controller', 'controller_node',
                                                   'controller_node'),
         ('capsubot_bag', 'recorder', 'recorder'), ('capsubot_bag', 'player', 'player'),
         ('capsubot_tracker', 'tracker_node', 'tracker_node'),
         ('capsubot_tracker', 'camera_sim_node', 'camera_sim_node')]


@pytest.mark.parametrize('package, executable, node', NODES)
def test_a_misspelt_parameter_is_refused_by_every_node(tmp_path, package, executable, node):
    params = tmp_path / 'typo.yaml'
    params.write_text(f'{node}:\n  ros__parameters:\n    no_such_parameter: 1.0\n')
    process = NodeProcess.node(package, executable, tmp_path, params_file=params)
    with process:
        assert process.wait(timeout=120) != 0
    assert f'unknown parameter(s) for /{node}: no_such_parameter' in process.output()


def test_a_file_without_the_node_section_is_refused(tmp_path):
    params = tmp_path / 'other.yaml'
    params.write_text('controller:\n  ros__parameters:\n    command_timeout: 2.0\n')
    process = NodeProcess.node('capsubot_controller', 'controller_node', tmp_path, params_file=params)
    with process:
        assert process.wait(timeout=120) != 0
    assert 'has no section for node /controller_node (its sections: controller)' in process.output()


@pytest.mark.parametrize('content, message', [
    ('driver:\n  ros__parameters:\n    max_voltage: 5.0\n', 'section "driver" of'),
    (None, 'does not exist'),
])
def test_capsubot_up_refuses_a_bad_params_file_before_starting_anything(tmp_path, content, message):
    params = tmp_path / 'mine.yaml'
    if content is not None:
        params.write_text(content)
    result = subprocess.run([CAPSUBOT, 'up', '--params', str(params)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2
    assert message in result.stdout + result.stderr
    assert 'is up' not in result.stdout


HELP_NODES = NODES + [('capsubot_driver', 'driver_node', 'driver_node')]


@pytest.mark.parametrize('package, executable, node', HELP_NODES)
def test_help_lists_every_parameter_with_its_unit_and_range(tmp_path, package, executable, node):
    from capsubot_bringup.reference_docs import node_tables
    [table] = [t for t in node_tables() if t.node == node]
    result = subprocess.run([str(INSTALL / package / 'lib' / package / executable), '--help'],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for spec in table:
        line = next((text for text in result.stdout.splitlines()
                     if text.startswith(f'  {spec.name} (')), None)
        assert line is not None, spec.name
        assert not spec.unit or f'{spec.type} [{spec.unit}]' in line, line
        assert spec.range_text() in line, line


@pytest.mark.parametrize('package, executable, content, message', [
    ('capsubot_controller', 'controller_node',
     'controller_node:\n  ros__parameters:\n    cmd_timeout: 2.0\n',
     "parameter 'cmd_timeout' was renamed 'command_timeout'"),
    ('capsubot_bag', 'player', 'player:\n  ros__parameters:\n    rate: 2.0\n',
     "parameter 'rate' was renamed 'playback_rate'"),
])
def test_a_renamed_parameter_is_refused_with_its_new_name(tmp_path, package, executable,
                                                          content, message):
    params = tmp_path / 'old.yaml'
    params.write_text(content)
    process = NodeProcess.node(package, executable, tmp_path, params_file=params)
    with process:
        assert process.wait(timeout=120) == 2
    assert message in process.output() and f'in parameter file {params}' in process.output()


def test_capsubot_play_refuses_the_old_rate_option_with_the_new_one(tmp_path):
    result = subprocess.run([CAPSUBOT, 'play', str(tmp_path), '--rate', '2'], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert "option '--rate' was renamed '--playback-rate'" in result.stderr
