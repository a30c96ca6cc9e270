"""`capsubot velocity` and `capsubot paper`, run as the installed command in a subprocess."""
import csv
import json
import math
import shutil
import subprocess

import pytest

from capsubot_sim.model import ModelParams, save_model_file, steady_state


def capsubot(*args, timeout=120):
    executable = shutil.which('capsubot')
    assert executable, 'capsubot is not on PATH (source env.sh first)'
    return subprocess.run([executable, *args], capture_output=True, text=True, timeout=timeout)


def test_velocity_json_matches_the_library():
    run = capsubot('velocity', '--period', '0.06', '--duty', '0.3', '--json')
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    expected = steady_state(ModelParams(), 0.06, 0.3)
    assert result['converged'] is True
    assert result['velocity_mps'] == pytest.approx(expected.velocity, rel=1e-12)
    assert result['velocity_dimensionless'] == pytest.approx(expected.velocity_dimensionless, rel=1e-12)
    assert result['method'] == expected.method
    assert result['periods'] == expected.periods
    assert (result['period'], result['duty'], result['amplitude_force']) == (0.06, 0.3, 1.25)


def test_velocity_text_and_amplitude_force():
    run = capsubot('velocity', '--period', '0.1', '--duty', '0.2', '--amplitude-force', '1.0')
    assert run.returncode == 0, run.stderr
    expected = steady_state(ModelParams(), 0.1, 0.2, force=1.0)
    assert f'V = {expected.velocity:.9g} m/s' in run.stdout
    assert f'V c / (F0 omega) = {expected.velocity_dimensionless:.9g}' in run.stdout
    assert 'converged (newton' in run.stdout


@pytest.mark.parametrize('args, named', [
    (['--period', '0.05', '--duty', '1.5'], '--duty'),
    (['--period', '0.05', '--duty', '0'], '--duty'),
    (['--period', '0.05', '--duty', 'nan'], '--duty'),
    (['--period', 'nan', '--duty', '0.3'], '--period'),
    (['--period', '-0.05', '--duty', '0.3'], '--period'),
    (['--period', '0', '--duty', '0.3'], '--period'),
    (['--period', '0.05', '--duty', '0.3', '--amplitude-force', '-1'], '--amplitude-force'),
    (['--period', '1e6', '--duty', '0.3'], '--period: must lie in (0, 90.7828] s (1000 natural periods'),
    (['--period', '0.05', '--duty', '0.3', '--amplitude', '12', '--amplitude-force', '1'], '--amplitude-force'),
])
def test_velocity_rejects_invalid_input_naming_the_argument(args, named):
    run = capsubot('velocity', *args, '--json')
    assert run.returncode != 0
    assert f'argument {named}' in run.stderr
    assert run.stdout == ''


def test_velocity_of_a_model_file_and_its_errors(tmp_path):
    model = ModelParams(coil_time_constant=0.002, force_gradient=15.0, nominal_voltage=24.0)
    path = save_model_file(tmp_path / 'robot.yaml', model)
    run = capsubot('velocity', '--period', '0.08', '--duty', '0.35', '--model', str(path), '--amplitude', '18',
                   '--json')
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    expected = steady_state(model, 0.08, 0.35, amplitude=18.0)
    assert result['velocity_mps'] == pytest.approx(expected.velocity, rel=1e-12)
    assert result['amplitude_v'] == 18.0 and result['model'] == model.as_dict()
    assert result['amplitude_force'] == pytest.approx(1.25 * 0.75)
    run = capsubot('velocity', '--period', '0.08', '--duty', '0.35', '--model', str(path), '--amplitude-force', '1')
    assert run.returncode == 2 and 'give the on-voltage with --amplitude' in run.stderr
    (tmp_path / 'bad.yaml').write_text('model:\n  mu: -1\n')
    run = capsubot('velocity', '--period', '0.08', '--duty', '0.35', '--model', str(tmp_path / 'bad.yaml'))
    assert run.returncode == 2 and 'model.mu must be finite and >= 0' in run.stderr


def test_paper_reproduction_writes_plots_tables_and_summary(tmp_path):
    out = tmp_path / 'paper'
    # The overlaid model: the paper's with a lagging coil and a force that grows as the core is pulled in.
    overlay = save_model_file(tmp_path / 'prototype.yaml',
                              ModelParams(coil_time_constant=0.003, force_gradient=30.0, mu=0.25))
    run = capsubot('paper', '--out', str(out), '--model', str(overlay))
    assert run.returncode == 0, run.stdout + run.stderr
    for name in ('fig2.png', 'fig3.png'):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with (out / 'fig2.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 199
    row = next(r for r in rows if r['duty'] == '0.3')
    mirrored = next(r for r in rows if r['duty'] == '0.7')
    for column in ('V_dimensionless_omegaT_0.66x2pi', 'V_dimensionless_omegaT_1.10x2pi'):
        assert float(row[column]) == pytest.approx(-float(mirrored[column]), rel=1e-8)
    assert float(row['V_dimensionless_omegaT_0.66x2pi']) < 0.0 < float(row['V_dimensionless_omegaT_1.10x2pi'])
    with (out / 'fig3.csv').open() as handle:
        fig3 = list(csv.DictReader(handle))
    assert len(fig3) > 400
    summary = (out / 'summary.md').read_text()
    assert '| 1.00 |' in summary and '| 1.14 |' in summary and '| NO |' not in summary
    residual_line = next(line for line in summary.splitlines() if 'max |V(tau) + V(1 - tau)|' in line)
    assert float(residual_line.rsplit('=', 1)[1]) < 1e-9
    assert not math.isnan(float(residual_line.rsplit('=', 1)[1]))
    # The overlay: its curves in the CSVs, its extremes and sign changes beside the measurements.
    assert 'V_model_dimensionless_omegaT_1.10x2pi' in rows[0]
    assert {'V_model_dimensionless_duty_0.3', 'V_model_dimensionless_duty_0.7'} <= set(fig3[0])
    model_row = float(row['V_model_dimensionless_omegaT_0.66x2pi'])
    assert math.isfinite(model_row) and model_row != float(row['V_dimensionless_omegaT_0.66x2pi'])
    assert "## prototype beside the prototype's measurements" in summary and '| 1.10 |' in summary
    assert '+0.104' in summary and '| 0.3 |' in summary and '| 0.82 |' in summary
    # summary.json: each of the paper's numbers beside the model's, with the error and the tolerances.
    record = json.loads((out / 'summary.json').read_text())
    assert record['reproduction']['paper_matches'][0]['paper_2pi'] == 1.0
    prototype = record['prototype']
    assert prototype['model']['force_gradient'] == 30.0 and prototype['label'] == 'prototype'
    table2 = {(row['omega_T_2pi'], row['extreme']): row for row in prototype['table2']}
    assert table2[(1.1, 'max')]['paper'] == 0.104 and 0.0 < table2[(1.1, 'max')]['model_duty'] < 0.5
    row = table2[(0.66, 'min')]
    assert row['relative_error'] == pytest.approx((row['model'] - row['paper']) / abs(row['paper']))
    assert [row['paper'] for row in prototype['tau_c']] == [0.53453, 0.51141]
    assert all(0.3 < row['model'] < 0.7 for row in prototype['tau_c'])
    assert [(row['duty'], row['paper_2pi']) for row in prototype['sign_changes']] == [(0.3, 0.82), (0.7, 0.77)]
    for row in prototype['sign_changes']:
        assert row['error_2pi'] == pytest.approx(row['model_2pi'] - row['paper_2pi'])
        assert row['model_2pi'] in row['all_model_2pi']
    criteria = prototype['criteria']
    assert criteria['table2_relative_tolerance'] == 0.15 and criteria['sign_change_tolerance_2pi'] == 0.03
    assert criteria['table2_met'] == (criteria['worst_table2_relative_error'] <= 0.15)
