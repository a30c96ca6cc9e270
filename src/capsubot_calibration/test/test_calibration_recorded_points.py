"""Measured points of a recorded sweep (recorded_points.measured_points), `capsubot identify` and
`capsubot map build --from-bag` on it: a duty sweep whose velocities come from a model with
a friction coefficient hidden from the fit."""
from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from capsubot_bag import analysis
from capsubot_calibration.recorded_points import measured_points
from capsubot_sim.model import ModelParams, load_model_file, steady_state_grid

HIDDEN = ModelParams(mu=0.34)
PERIOD = 0.06
DUTIES = tuple(np.round(np.arange(0.15, 0.86, 0.1), 3))


@pytest.fixture
def model_sweep(tmp_path, synthetic_sweep):
    """A bag of a duty sweep at 60 ms whose stretches move at the hidden model's V."""
    sweep = synthetic_sweep(period=PERIOD, duties=DUTIES, dwell=1.5, noise=1e-6, wobble=1e-4)
    truth = steady_state_grid(HIDDEN, np.full(len(DUTIES), PERIOD), np.array(DUTIES), amplitude=12.0).velocity
    table = dict(zip(DUTIES, truth, strict=True))
    sweep.velocity = lambda duty: float(table[round(duty, 3)])
    sweep.write(tmp_path / 'sweep')
    return tmp_path / 'sweep', truth


def capsubot(*args, timeout=300):
    executable = shutil.which('capsubot')
    assert executable, 'capsubot is not on PATH (source env.sh first)'
    return subprocess.run([executable, *args], capture_output=True, text=True, timeout=timeout)


def test_measured_points_are_the_stretches_of_the_sweep(model_sweep):
    bag, truth = model_sweep
    points, skipped = measured_points(bag, settle=0.3)
    assert len(points) == len(DUTIES) and skipped == []  # the final stop is no point
    assert points.duty.tolist() == pytest.approx(list(DUTIES))
    assert np.all(points.period == pytest.approx(PERIOD)) and np.all(points.amplitude == 12.0)
    np.testing.assert_allclose(points.velocity, truth, rtol=0, atol=2e-6)
    assert np.all(points.uncertainty > 0) and points.origin[0].startswith('sweep stretch 0: /capsubot/schedule 1, ')
    with pytest.raises(ValueError, match='no driving stretch measured over 3 or more whole periods'):
        measured_points(bag, settle=10.0)


def test_identify_and_map_build_from_the_bag(model_sweep, tmp_path):
    bag, truth = model_sweep
    run = capsubot('identify', str(bag), '--fit', 'mu', '--settle', '0.3', '--out', str(tmp_path / 'robot.yaml'),
                   '--json')
    assert run.returncode == 0, run.stderr
    record = json.loads(run.stdout)
    assert record['parameters']['mu'] == pytest.approx(0.34, rel=0.01)
    low, high = record['ci95']['mu']
    assert low < record['parameters']['mu'] < high and record['points'] == len(DUTIES)
    assert record['residual_rms_mps'] < 1e-4 and record['sources'] == [str(bag)]
    assert load_model_file(tmp_path / 'robot.yaml').mu == pytest.approx(record['parameters']['mu'])
    assert (tmp_path / 'robot.png').read_bytes()[:4] == b'\x89PNG'

    run = capsubot('map', 'build', '--from-bag', str(bag), '--settle', '0.3', '--out', str(tmp_path / 'm.npz'),
                   '--period-min', '0.05', '--period-max', '0.07')
    assert run.returncode == 0, run.stderr
    assert f'measured map from {len(DUTIES)} points' in run.stdout
    from capsubot_controller import velocity_map as vm
    measured = vm.load(tmp_path / 'm.npz')
    known = measured.converged
    assert measured.measured and set(measured.period_steps[known].tolist()) == {60}
    at = known & (measured.on_steps == 21)  # duty 0.35, measured
    assert measured.velocity[at][0] == pytest.approx(truth[DUTIES.index(0.35)], abs=2e-6)


def test_analyze_draws_the_curve_of_the_model_it_is_given(model_sweep, tmp_path):
    bag, truth = model_sweep
    report = analysis.analyze_bag(bag, tmp_path / 'out', settle=0.3, plots=False, params=HIDDEN)
    [sweep] = report['sweeps']
    curve = sweep['model']
    assert curve['params'] == HIDDEN.as_dict() and curve['nominal_voltage_V'] == 12.0
    at = np.interp(0.35, curve['x'], curve['velocity'])
    assert at == pytest.approx(truth[DUTIES.index(0.35)], rel=0.05)  # the curve through the measurements


def test_identify_refuses_a_damaged_recording_and_lists_every_point_with_its_provenance(
        tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(period=PERIOD, duties=DUTIES, dwell=1.5, noise=1e-6, wobble=1e-4)
    truth = steady_state_grid(HIDDEN, np.full(len(DUTIES), PERIOD), np.array(DUTIES), amplitude=12.0).velocity
    table = dict(zip(DUTIES, truth, strict=True))
    sweep.velocity = lambda duty: float(table[round(duty, 3)])
    sweep.write(tmp_path / 'damaged', dropped_schedules={3})  # duty 0.35 lost: 0.25 would absorb it
    run = capsubot('identify', str(tmp_path / 'damaged'), '--fit', 'mu', '--settle', '0.3')
    assert run.returncode == 1, run.stdout + run.stderr
    assert 'stretch 1 (' in run.stderr and 'schedule 3 missing' in run.stderr and '--skip-damaged' in run.stderr
    assert 'fitted' not in run.stdout, 'nothing is fitted'

    run = capsubot('identify', str(tmp_path / 'damaged'), '--fit', 'mu', '--settle', '0.3', '--skip-damaged')
    assert run.returncode == 0, run.stdout + run.stderr
    assert f'{len(DUTIES) - 2} points:' in run.stdout
    assert 'left out (damaged): damaged stretch 1 ' in run.stdout
    assert 'damaged stretch 0: /capsubot/schedule 1, 1000.000-1001.500 s' in run.stdout
    run = capsubot('identify', str(tmp_path / 'damaged'), '--fit', 'mu', '--settle', '0.3', '--skip-damaged',
                   '--json')
    record = json.loads(run.stdout)
    assert [m['duty'] for m in record['measurements']] == pytest.approx([d for d in DUTIES if d not in (0.25, 0.35)])
    assert record['measurements'][0]['origin'].startswith('damaged stretch 0: /capsubot/schedule 1,')
    assert len(record['skipped_damaged']) == 1
    assert record['parameters']['mu'] == pytest.approx(0.34, rel=0.01), 'the sound points still identify it'
