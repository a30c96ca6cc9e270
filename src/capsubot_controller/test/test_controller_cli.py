"""`capsubot map show|query` through the package's argparse subcommands."""
import argparse
import json
import math

import matplotlib.image
import numpy as np
import pytest

from capsubot_controller import cli
from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import VelocityChooser


def run(*argv) -> int:
    parser = argparse.ArgumentParser(prog='capsubot')
    cli.add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


@pytest.fixture(scope='module')
def built(tmp_path_factory):
    return vm.build(grid=vm.MapGrid(0.080, 0.100, 0.002)).save(tmp_path_factory.mktemp('cli') / 'map.npz')


def test_query_json_is_the_chooser_s_answer(built, capsys):
    assert run('map', 'query', str(built), '--velocity', '-0.004', '--json') == 0
    answer = json.loads(capsys.readouterr().out)
    assert {'period', 'duty', 'predicted_velocity', 'saturated'} <= set(answer)
    expected = VelocityChooser(vm.load(built)).choose(-0.004)
    assert answer['period'] == pytest.approx(expected.period)
    assert answer['duty'] == pytest.approx(expected.duty)
    assert answer['predicted_velocity'] == pytest.approx(expected.predicted_velocity)
    assert answer['predicted_velocity'] < 0 and answer['saturated'] is False
    assert run('map', 'query', str(built), '--velocity', '1.0', '--json') == 0
    assert json.loads(capsys.readouterr().out)['saturated'] is True
    assert run('map', 'query', str(built), '--velocity', '0.004', '--policy', 'fixed_period') == 0
    assert 'predicted +0.00' in capsys.readouterr().out


def test_query_refuses_nan_and_bad_files(built, tmp_path, capsys):
    assert run('map', 'query', str(built), '--velocity', 'nan') == 2
    assert 'finite' in capsys.readouterr().err
    garbage = tmp_path / 'garbage.npz'
    garbage.write_text('no')
    assert run('map', 'query', str(garbage), '--velocity', '0.01') == 1
    assert 'not a velocity map file' in capsys.readouterr().err


def test_show_draws_a_png(built, tmp_path):
    out = tmp_path / 'map.png'
    assert run('map', 'show', str(built), '--out', str(out)) == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 400 and image.shape[1] > 600
    # A diverging map: both red (V > 0) and blue (V < 0) areas are drawn.
    rgb = image[..., :3]
    assert np.any((rgb[..., 0] > 0.6) & (rgb[..., 2] < 0.4))
    assert np.any((rgb[..., 2] > 0.6) & (rgb[..., 0] < 0.4))
    assert not math.isnan(float(rgb.mean()))
