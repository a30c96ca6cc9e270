"""Velocity map: grid, build with the exact model, file round trip and refusals."""
import io
import json
import zipfile

import numpy as np
import pytest

from capsubot_controller import velocity_map as vm
from capsubot_sim.model import ModelParams
from controller_maps import SMALL_GRID, small_map


def test_default_grid_is_every_supply_command():
    grid = vm.MapGrid()
    period_steps, on_steps = grid.points()
    assert grid.period_steps_range == (20, 200)
    assert grid.size == len(period_steps) == sum(n - 1 for n in range(20, 201)) == 19729
    assert np.all((on_steps >= 1) & (on_steps <= period_steps - 1))
    assert len(set(zip(period_steps.tolist(), on_steps.tolist(), strict=True))) == grid.size


@pytest.mark.parametrize('kwargs, field', [
    ({'period_min': 0.0205}, 'period_min'),
    ({'period_min': 0.001}, 'period_min'),
    ({'period_max': 0.01}, 'period_max'),
    ({'step': -0.001}, 'step'),
    ({'step': float('nan')}, 'step'),
])
def test_invalid_grid_is_rejected_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        vm.MapGrid(**kwargs)


def test_round_trip_keeps_everything(tmp_path):
    original = small_map()
    path = original.save(tmp_path / 'small.npz')
    loaded = vm.load(path, expected_params=ModelParams(), expected_amplitude=12.0, expected_grid=SMALL_GRID)
    assert loaded.grid == SMALL_GRID and loaded.params == ModelParams()
    assert loaded.amplitude == 12.0 and loaded.nominal_voltage == 12.0
    assert loaded.code_version == 'test' and loaded.created == original.created
    for name in vm.ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
        assert getattr(loaded, name).dtype == getattr(original, name).dtype
    assert not list(tmp_path.glob('*.tmp'))  # written atomically, nothing left over


def test_file_is_readable_without_this_package(tmp_path):
    path = small_map().save(tmp_path / 'small.npz')
    with zipfile.ZipFile(path) as archive:
        header = json.loads(archive.read('header.json'))
    assert header['format'] == 'capsubot.velocity_map' and header['format_version'] == 2
    assert header['model_params'] == ModelParams().as_dict() and header['source'] == {'kind': 'model'}
    assert header['nominal_voltage'] == 12.0
    assert header['grid'] == {'period_min': 0.02, 'period_max': 0.05, 'step': 0.01, 'points': 10}
    assert header['arrays']['velocity']['unit'] == 'm/s'
    assert header['force'] == pytest.approx(1.25)
    with np.load(path, allow_pickle=False) as arrays:
        np.testing.assert_array_equal(arrays['velocity'], small_map().velocity)
        np.testing.assert_array_equal(arrays['duty'], [1 / 2, 1 / 3, 2 / 3, 1 / 4, 2 / 4, 3 / 4,
                                                       1 / 5, 2 / 5, 3 / 5, 4 / 5])


def rewrite(source, target, *, header=None, drop=(), replace=None):
    """Copy a map file, changing its header (a function of the dict) or members."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, 'w') as new:
        for name in old.namelist():
            if name in drop:
                continue
            data = old.read(name)
            if name == 'header.json' and header is not None:
                data = json.dumps(header(json.loads(data))).encode()
            if replace and name in replace:
                buffer = io.BytesIO()
                np.lib.format.write_array(buffer, replace[name])
                data = buffer.getvalue()
            new.writestr(name, data)
    return target


@pytest.fixture
def saved(tmp_path):
    return small_map().save(tmp_path / 'good.npz')


def refused(path, match, **expectations):
    with pytest.raises(vm.MapFileError, match=match) as error:
        vm.load(path, **expectations)
    return str(error.value)


def test_refuses_a_file_that_is_not_a_map(tmp_path):
    garbage = tmp_path / 'garbage.npz'
    garbage.write_bytes(b'\x00not a zip at all' * 10)
    refused(garbage, 'not a velocity map file')
    refused(tmp_path / 'missing.npz', 'no such map file')
    plain = tmp_path / 'plain.npz'
    np.savez(plain, velocity=np.zeros(3))
    refused(plain, 'header.json missing')


def test_refuses_other_format_or_version(saved, tmp_path):
    refused(rewrite(saved, tmp_path / 'v3.npz', header=lambda h: {**h, 'format_version': 3}),
            'format version 3; this code reads versions 1, 2')
    refused(rewrite(saved, tmp_path / 'other.npz', header=lambda h: {**h, 'format': 'bag'}),
            "format is 'bag'")
    broken = tmp_path / 'broken.npz'
    with zipfile.ZipFile(broken, 'w') as archive:
        archive.writestr('header.json', '{"format": ')
    refused(broken, 'not valid JSON')


def test_refuses_malformed_contents(saved, tmp_path):
    refused(rewrite(saved, tmp_path / 'short.npz', replace={'velocity.npy': np.zeros(9)}),
            r"'velocity' has shape \(9,\)")
    refused(rewrite(saved, tmp_path / 'nodata.npz', drop={'energy_per_metre.npy'}),
            "'energy_per_metre' missing")
    refused(rewrite(saved, tmp_path / 'kind.npz',
                    replace={'converged.npy': np.ones(10, dtype=float)}), 'converged.*dtype')
    shifted = np.arange(1, 11, dtype=np.int64)
    refused(rewrite(saved, tmp_path / 'points.npz', replace={'on_steps.npy': shifted}),
            'do not match the grid')
    refused(rewrite(saved, tmp_path / 'grid.npz',
                    header=lambda h: {**h, 'grid': {**h['grid'], 'period_max': 0.06}}),
            r'shape \(10,\), the grid needs \(15,\)')
    refused(rewrite(saved, tmp_path / 'params.npz',
                    header=lambda h: {**h, 'model_params': {**h['model_params'], 'mu': -1}}),
            'model_params invalid: mu')
    refused(rewrite(saved, tmp_path / 'fewer.npz',
                    header=lambda h: {**h, 'model_params': {'mu': 0.29}}),
            'model_params must have exactly the fields')
    refused(rewrite(saved, tmp_path / 'pickle.npz',
                    replace={'velocity.npy': np.array([object()] * 10, dtype=object)}),
            'velocity.*unreadable')


def test_refuses_a_map_built_for_other_parameters(saved):
    message = refused(saved, 'built for other parameters',
                      expected_params=ModelParams(mu=0.348, c=300.0))
    assert 'mu: file 0.29, expected 0.348' in message and 'c: file 256.23' in message
    refused(saved, 'amplitude: file 12.0 V, expected 9.0 V', expected_amplitude=9.0)
    refused(saved, 'nominal_voltage: file 12.0, expected 24.0',
            expected_params=ModelParams(nominal_voltage=24.0))
    refused(saved, 'coil_time_constant: file 0.0, expected 0.002',
            expected_params=ModelParams(coil_time_constant=0.002))
    refused(saved, 'grid step', expected_grid=vm.MapGrid(0.02, 0.05, 0.005))
    assert len(vm.load(saved, expected_params=ModelParams())) == 10  # the right ones pass


def test_build_with_the_model_is_antisymmetric_and_consistent():
    grid = vm.MapGrid(period_min=0.060, period_max=0.063, step=0.001)
    progress = []
    built = vm.build(grid=grid, progress=progress.append)
    assert len(built) == grid.size == 59 + 60 + 61 + 62 and progress[-1] == grid.size
    assert built.converged.mean() > 0.95
    assert 'capsubot_controller' in built.code_version and built.created.endswith('+00:00')
    # Paper eq. (9): V(tau) = -V(1 - tau); on the grid k <-> n - k.
    lookup = {(n, k): v for n, k, v, ok in zip(built.period_steps, built.on_steps,
                                               built.velocity, built.converged, strict=True) if ok}
    pairs = [(v, lookup[(n, n - k)]) for (n, k), v in lookup.items() if (n, n - k) in lookup]
    assert len(pairs) > 100
    scale = max(abs(v) for v, _ in pairs)
    assert max(abs(v + w) for v, w in pairs) <= 1e-6 * scale
    moving = built.converged & (np.abs(built.velocity) > 1e-3 * scale)
    assert np.all(np.isfinite(built.energy_per_metre[moving]))
    assert np.all(built.energy_per_metre[moving] > 0)
    assert np.all(np.isnan(built.velocity[~built.converged]))


def test_the_ideal_map_holds_the_velocities_of_the_library_defaults():
    from capsubot_sim.model import steady_state_grid
    built = vm.build(grid=vm.MapGrid(period_min=0.085, period_max=0.095, step=0.001))  # around resonance
    expected = steady_state_grid(ModelParams(), built.period, built.duty, amplitude=12.0)
    assert expected.converged.all()
    np.testing.assert_array_equal(built.velocity, expected.velocity)


def test_amplitude_scales_the_force():
    grid = vm.MapGrid(period_min=0.100, period_max=0.100, step=0.010)
    full = vm.build(grid=grid, amplitude=12.0)
    half = vm.build(grid=grid, amplitude=6.0)
    assert half.force == pytest.approx(0.625)
    assert not np.allclose(full.velocity, half.velocity)
    with pytest.raises(ValueError, match='amplitude'):
        vm.build(grid=grid, amplitude=0.0)


def test_cached_default_is_built_once(tmp_path):
    grid = vm.MapGrid(period_min=0.050, period_max=0.052, step=0.001)
    logged = []
    first, path = vm.load_or_build_cached(grid=grid, cache_dir=tmp_path, log=logged.append)
    assert path.exists() and path.parent == tmp_path / 'maps'
    assert any('building' in line for line in logged)
    logged.clear()
    second, same_path = vm.load_or_build_cached(grid=grid, cache_dir=tmp_path, log=logged.append)
    assert same_path == path and not logged
    np.testing.assert_array_equal(first.velocity, second.velocity)
    other, other_path = vm.load_or_build_cached(ModelParams(mu=0.3), grid, cache_dir=tmp_path)
    assert other_path != path and other.params.mu == 0.3


def test_reads_a_version_1_file_of_the_ideal_model(saved, tmp_path):
    def as_version_1(header):
        old = {key: value for key, value in header.items() if key != 'source'}
        table1 = {name: header['model_params'][name] for name in ('M', 'm', 'c', 'F0', 'mu', 'g')}
        return {**old, 'format_version': 1, 'model_params': table1, 'nominal_voltage': 12.0}

    old = rewrite(saved, tmp_path / 'v1.npz', header=as_version_1)
    loaded = vm.load(old, expected_params=ModelParams(), expected_amplitude=12.0)
    assert loaded.params == ModelParams() and not loaded.measured
    np.testing.assert_array_equal(loaded.velocity, small_map().velocity)


def test_a_map_of_an_identified_model_holds_its_velocities():
    from capsubot_sim.model import steady_state_grid
    model = ModelParams(coil_time_constant=0.002, force_gradient=20.0, mu=0.27)
    grid = vm.MapGrid(period_min=0.060, period_max=0.061, step=0.001)
    built = vm.build(model, grid, amplitude=10.0)
    assert built.params == model and built.source == {'kind': 'model', 'engine': 'integrator', 'outside_force_law': 0}
    expected = steady_state_grid(model, built.period, built.duty, amplitude=10.0, max_periods=vm.MAP_MAX_PERIODS,
                                 retry_from_rest=False)
    np.testing.assert_array_equal(built.velocity, np.where(expected.converged, expected.velocity, np.nan))
    assert built.converged.mean() > 0.95
    assert built.force == pytest.approx(1.25 * 10.0 / 12.0)


def test_orbits_beyond_the_force_law_are_not_map_points():
    # At this parametric resonance of the prototype-like model an orbit with metres of core travel
    # converges (V ~ 2 m/s): the force law, 1 + force_gradient * xi, has long turned negative there.
    model = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
    built = vm.build(model, vm.MapGrid(period_min=0.185, period_max=0.185, step=0.001))
    assert built.source['outside_force_law'] >= 1
    assert np.nanmax(np.abs(built.velocity)) < 0.2
    assert not built.converged[built.on_steps == 49][0]  # duty 49/185 = 0.265, the 2 m/s orbit
