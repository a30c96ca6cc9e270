"""`capsubot map build` through the package's argparse subcommands: a model map with its grid,
bad grids and numbers refused."""
import argparse

import pytest

from capsubot_calibration import cli
from capsubot_controller import velocity_map as vm


def run(*argv) -> int:
    parser = argparse.ArgumentParser(prog='capsubot')
    cli.add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_build_writes_the_grid_asked_for_with_a_progress_bar(tmp_path, capsys):
    path = tmp_path / 'bar.npz'
    assert run('map', 'build', '--out', str(path), '--period-min', '0.06', '--period-max',
               '0.064', '--jobs', '2', '--amplitude', '10') == 0
    captured = capsys.readouterr()
    assert '100%' in captured.err and 'point' in captured.err  # tqdm's bar
    assert f'wrote {path}' in captured.out
    loaded = vm.load(path, expected_amplitude=10.0)
    assert loaded.grid == vm.MapGrid(0.06, 0.064, 0.001) and len(loaded) == 59 + 60 + 61 + 62 + 63


@pytest.mark.parametrize('argv, message', [
    (['--period-min', '0.0205'], 'period_min'),
    (['--period-max', '0.01'], 'period_max'),
])
def test_build_rejects_a_bad_grid(tmp_path, capsys, argv, message):
    assert run('map', 'build', '--out', str(tmp_path / 'x.npz'), *argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / 'x.npz').exists()


def test_build_rejects_bad_numbers_at_parse_time(tmp_path):
    with pytest.raises(SystemExit):
        run('map', 'build', '--out', str(tmp_path / 'x.npz'), '--step', '-1')
    with pytest.raises(SystemExit):
        run('map', 'build', '--out', str(tmp_path / 'x.npz'), '--jobs', '0')


def test_identify_help_states_the_search_defaults_the_fit_uses(capsys):
    from capsubot_calibration.fit_search import DEFAULT_STARTS
    from capsubot_calibration.identify import DEFAULT_MAX_EVALUATIONS
    with pytest.raises(SystemExit):
        run('identify', '--help')
    text = ' '.join(capsys.readouterr().out.split())
    assert f'until one explains the data (default {DEFAULT_STARTS})' in text
    assert f'(default {DEFAULT_MAX_EVALUATIONS})' in text
