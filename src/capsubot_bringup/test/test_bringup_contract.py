"""The node contract across the packages: generated docs, the topics table, the config files."""
import ast
import pathlib

import pytest
import yaml

from capsubot_bringup import reference_docs
from capsubot_common import topics

ROOT = pathlib.Path(__file__).resolve().parents[3]
SRC = ROOT / 'src'
CONFIG = SRC / 'capsubot_bringup' / 'config'
# Every module that creates publishers or subscriptions, and who it is in the topics table.
ROLES = {
    'capsubot_sim/capsubot_sim/sim_node.py': 'sim_node',
    'capsubot_driver/capsubot_driver/driver_node.py': 'driver_node',
    'capsubot_controller/capsubot_controller/controller_node.py': 'controller_node',
    'capsubot_bag/capsubot_bag/recorder_node.py': 'recorder',
    'capsubot_bag/capsubot_bag/player_node.py': 'player',
    'capsubot_bringup/capsubot_bringup/drive.py': 'capsubot drive',
    'capsubot_bringup/capsubot_bringup/up.py': 'capsubot up',
    'capsubot_driver/capsubot_driver/cli.py': 'capsubot pwm',
    'capsubot_calibration/capsubot_calibration/sweep_runner.py': 'capsubot sweep',
    'capsubot_tracker/capsubot_tracker/tracker_node.py': 'tracker_node',
    'capsubot_tracker/capsubot_tracker/camera_sim_node.py': 'camera_sim_node',
}
# The bag nodes' own topics are those of the recording or the graph, with their QoS.
RECORDED_TOPICS = {'capsubot_bag/capsubot_bag/recorder_node.py': 'create_subscription',
                   'capsubot_bag/capsubot_bag/player_node.py': 'create_publisher'}


def test_the_generated_docs_match_the_code():
    for name, text in reference_docs.generated().items():
        path = ROOT / 'docs' / name
        assert path.exists() and path.read_text() == text, (
            f'{path} differs from the code: run `python -m capsubot_bringup.reference_docs` '
            'and commit the result')


def test_the_check_mode_names_stale_files(tmp_path, capsys):
    assert reference_docs.main(['--check', '--out', str(tmp_path)]) == 1
    assert 'parameters.md' in capsys.readouterr().err
    assert reference_docs.main(['--out', str(tmp_path)]) == 0
    assert reference_docs.main(['--check', '--out', str(tmp_path)]) == 0


def _topic_uses(path: pathlib.Path):
    """(kind, topics.NAME) of each ros_topics.publisher/subscription call, and the names of
    other create_publisher/create_subscription calls."""
    uses, direct = [], []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        name = node.func.attr
        if name in ('create_publisher', 'create_subscription'):
            direct.append(name)
        owner = node.func.value
        if name in ('publisher', 'subscription') and isinstance(owner, ast.Name) \
                and owner.id == 'ros_topics':
            topic = node.args[1]
            assert isinstance(topic, ast.Attribute) and topic.value.id == 'topics', ast.dump(topic)
            uses.append((name, topic.attr))
    return uses, direct


@pytest.mark.parametrize('module, role', ROLES.items())
def test_every_topic_a_node_uses_is_in_the_table_with_that_node(module, role):
    uses, direct = _topic_uses(SRC / module)
    assert uses, f'{module} creates no endpoint from the table'
    for kind, attribute in uses:
        topic = getattr(topics, attribute)
        ends = topic.publishers if kind == 'publisher' else topic.subscribers
        assert role in ends, f'{module}: {role} is not among the {kind}s of {topic.name}'
    assert direct == ([RECORDED_TOPICS[module]] if module in RECORDED_TOPICS else []), module


@pytest.mark.parametrize('file, section', [('driver.yaml', '/**/driver_node'),
                                           ('sim.yaml', '/**/sim_node'),
                                           ('controller.yaml', '/**/controller_node'),
                                           ('recorder.yaml', '/**/recorder'),
                                           ('tracker.yaml', '/**/tracker_node'),
                                           ('camera_sim.yaml', '/**/camera_sim_node')])
def test_the_installed_config_files_hold_valid_values_of_declared_parameters(file, section):
    table = next(t for t in reference_docs.node_tables() if section.endswith('/' + t.node))
    values = yaml.safe_load((CONFIG / file).read_text())[section]['ros__parameters']
    assert set(values) <= set(table.names)
    for name, value in values.items():
        assert table[name].problem(value) == '', (file, name)
        assert value == table[name].default, (file, name)


@pytest.mark.parametrize('table', reference_docs.node_tables(), ids=lambda t: t.node)
def test_every_number_has_a_range_and_every_parameter_a_description(table):
    for spec in table:
        assert spec.description, spec.name
        if spec.is_number:
            assert spec.range is not None, spec.name
