"""Maps of measurements: V interpolated from measured points along a sweep or over an area, saved and
loaded as the controller reads them."""
import numpy as np
import pytest

from capsubot_calibration.measured_map import build_measured
from capsubot_calibration.points import MeasuredPoints
from capsubot_controller import velocity_map as vm
from capsubot_sim.model import ModelParams


def _points(period, duty, velocity, amplitude=12.0, uncertainty=None):
    period, duty, velocity = (np.asarray(a, dtype=float) for a in (period, duty, velocity))
    sigma = np.full(period.size, np.nan) if uncertainty is None else np.asarray(uncertainty, dtype=float)
    return MeasuredPoints(period, duty, np.full(period.size, amplitude), velocity, sigma,
                          tuple(f'p{i}' for i in range(period.size)))


MEASURED_GRID = vm.MapGrid(period_min=0.05, period_max=0.08, step=0.01)  # periods of 5..8 steps


def test_a_measured_duty_sweep_gives_that_period_only(tmp_path):
    points = _points([0.06] * 4, [0.2, 0.4, 0.6, 0.8], [-0.01, -0.005, 0.005, 0.01])
    measured = build_measured(points, MEASURED_GRID, sources=['sweep.csv'])
    assert measured.measured and measured.params is None and measured.force is None
    at_60 = measured.period_steps == 6
    known = measured.converged
    assert np.all(known == (at_60 & (measured.duty >= 0.2 - 1e-12) & (measured.duty <= 0.8 + 1e-12)))
    # duty 3/6 = 0.5 lies half-way between 0.4 and 0.6
    half = np.flatnonzero(at_60 & (measured.on_steps == 3))[0]
    assert measured.velocity[half] == pytest.approx(0.0, abs=1e-15)
    quarter = np.flatnonzero(at_60 & (measured.on_steps == 2))[0]  # 1/3: between 0.2 and 0.4
    assert measured.velocity[quarter] == pytest.approx(-0.01 + (1 / 3 - 0.2) / 0.2 * 0.005)
    assert np.all(np.isnan(measured.velocity[~known]))
    assert measured.energy_per_metre[quarter] == pytest.approx((1 / 3) / abs(measured.velocity[quarter]))
    path = measured.save(tmp_path / 'measured.npz')
    loaded = vm.load(path, expected_params=ModelParams(mu=0.5), expected_amplitude=12.0)  # no model to refuse
    assert loaded.measured and loaded.source['from'] == ['sweep.csv'] and loaded.source['points'] == 4
    assert 'along the sweep at T = 0.06 s' in loaded.source['interpolation']
    header = loaded.header()
    assert header['model_params'] is None and header['arrays']['energy_per_metre']['unit'].startswith('s/m')
    with pytest.raises(vm.MapFileError, match='amplitude: file 12.0 V, expected 10.0 V'):
        vm.load(path, expected_amplitude=10.0)


def test_a_measured_period_sweep_and_an_area_of_points():
    sweep = build_measured(_points([0.05, 0.06, 0.07, 0.08], [0.4] * 4, [0.001, 0.002, 0.004, 0.008]),
                           MEASURED_GRID)
    known = sweep.converged
    # The on-step nearest duty 0.4 at each period: 2/5, 2/6 or 3/6? |k/n - 0.4| <= 1/(2n)
    assert set(zip(sweep.period_steps[known].tolist(), sweep.on_steps[known].tolist(), strict=True)) == {
        (5, 2), (6, 2), (7, 3), (8, 3)}
    area = build_measured(_points([0.05, 0.08, 0.05, 0.08], [0.2, 0.2, 0.8, 0.8], [1.0, 2.0, 3.0, 4.0]),
                          MEASURED_GRID)
    inside = (area.duty > 0.2 + 1e-9) & (area.duty < 0.8 - 1e-9)
    assert np.all(area.converged[inside]) and not np.any(area.converged[(area.duty < 0.2 - 1e-9)])
    # linear data V = 1 + (T - 0.05) / 0.03 + 2.5 (tau - 0.2) / 0.6 ... is reproduced exactly
    at = np.flatnonzero((area.period_steps == 6) & (area.on_steps == 3))[0]  # T = 0.06, tau = 0.5
    assert area.velocity[at] == pytest.approx(1.0 + (0.01 / 0.03) + 2.0 * 0.5, rel=1e-12)
    assert 'Delaunay' in area.source['interpolation']


def test_measured_points_at_several_voltages_or_off_the_grid_are_refused():
    mixed = MeasuredPoints.concatenate([_points([0.06] * 3, [0.2, 0.5, 0.8], [1.0, 0.0, -1.0]),
                                        _points([0.06] * 3, [0.2, 0.5, 0.8], [2.0, 0.0, -2.0], amplitude=9.0)])
    with pytest.raises(ValueError, match='several on-voltages \\(9, 12 V\\)'):
        build_measured(mixed, MEASURED_GRID)
    assert build_measured(mixed, MEASURED_GRID, amplitude=9.0).amplitude == 9.0
    with pytest.raises(ValueError, match='no points at 5 V'):
        build_measured(mixed, MEASURED_GRID, amplitude=5.0)
    with pytest.raises(ValueError, match='cover no point of the map grid'):
        build_measured(_points([0.065] * 3, [0.2, 0.5, 0.8], [1.0, 0.0, -1.0]), MEASURED_GRID)
    with pytest.raises(ValueError, match='neither one period nor one duty'):
        build_measured(_points([0.05, 0.06, 0.07], [0.2, 0.3, 0.4], [1.0, 2.0, 3.0]), MEASURED_GRID)


def test_repeated_points_are_averaged_by_their_uncertainties():
    points = _points([0.06] * 4, [0.2, 0.2, 0.5, 0.8], [1.0, 2.0, 0.0, -1.0], uncertainty=[1.0, 0.5, 1.0, 1.0])
    measured = build_measured(points, MEASURED_GRID)
    at = np.flatnonzero((measured.period_steps == 6) & (measured.on_steps == 3))[0]
    assert measured.source['points'] == 3
    assert measured.velocity[at] == pytest.approx(0.0)
    low = build_measured(points.subset([0, 1, 2, 3]), vm.MapGrid(0.06, 0.06, 0.01))
    # duty 1/6 lies below 0.2: unknown; 2/6 between 0.2 (weighted mean 1.8) and 0.5 (0.0)
    index = np.flatnonzero(low.on_steps == 2)[0]
    assert low.velocity[index] == pytest.approx(1.8 + (1 / 3 - 0.2) / 0.3 * (0.0 - 1.8))
