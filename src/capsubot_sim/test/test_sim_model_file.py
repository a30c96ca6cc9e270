"""The model file: one YAML format (a `model:` mapping, SI units) for commands and nodes."""
import math

import pytest
import yaml

from capsubot_sim.model import ModelFileError, ModelParams, load_model_file, save_model_file
from capsubot_sim.model.model_file import parse_model_document


def test_a_saved_model_reads_back_exactly_with_its_statistics_kept(tmp_path):
    params = ModelParams(mu=0.3141592653589793, F0=1.1e-3, coil_time_constant=2.5e-3, force_exponent=1.25,
                         force_gradient=-17.5, nominal_voltage=24.0)
    path = save_model_file(tmp_path / 'sub' / 'robot.yaml', params, description='rail 1, 2024-05-02',
                           identification={'fitted': ['mu'], 'ci95': {'mu': [0.31, 0.32]}})
    assert load_model_file(path) == params
    document = yaml.safe_load(path.read_text())
    assert document['description'] == 'rail 1, 2024-05-02'
    assert document['identification']['ci95']['mu'] == [0.31, 0.32]
    assert set(document['model']) == set(ModelParams().as_dict())
    text = path.read_text()
    assert '# L/R of the coil (s)' in text and 'F0:' in text
    assert list(tmp_path.joinpath('sub').iterdir()) == [path]  # no temporary file left


def test_missing_fields_take_the_defaults_and_integers_are_numbers(tmp_path):
    path = tmp_path / 'm.yaml'
    path.write_text('model:\n  mu: 0.35\n  c: 300\n')
    assert load_model_file(path) == ModelParams(mu=0.35, c=300.0)


@pytest.mark.parametrize('text, message', [
    ('[1, 2]', 'expected a mapping with a "model:" section'),
    ('mu: 0.3\n', r"unknown top-level key\(s\) \['mu'\]"),
    ('description: x\n', 'no "model:" mapping'),
    ('model: 3\n', '"model" must be a mapping'),
    ('model:\n  friction: 0.3\n', r"unknown model parameter\(s\) \['friction'\]"),
    ('model:\n  mu: high\n', r"model.mu must be a number \(dimensionless\), got 'high'"),
    ('model:\n  coil_time_constant: true\n', r'model.coil_time_constant must be a number \(s\)'),
    ('model:\n  coil_time_constant: -0.001\n', 'model.coil_time_constant must be finite and >= 0 s'),
    ('model:\n  force_gradient: .nan\n', r'model.force_gradient must be finite \(1/m\)'),
    ('model: {mu: [0.3\n', 'not valid YAML'),
])
def test_a_bad_model_file_is_refused_naming_the_file_and_field(tmp_path, text, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ModelFileError, match=message) as caught:
        load_model_file(path)
    assert str(path) in str(caught.value)


def test_a_missing_model_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match='no such model file'):
        load_model_file(tmp_path / 'nowhere.yaml')
    assert issubclass(ModelFileError, ValueError)


def test_parse_accepts_a_document_already_read():
    assert parse_model_document({'model': {'F0': 2}}) == ModelParams(F0=2.0)
    with pytest.raises(ModelFileError):
        parse_model_document({'model': {'F0': math.inf}})
