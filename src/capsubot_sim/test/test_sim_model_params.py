"""ModelParams: Table 1 defaults, derived scales, validation messages."""
import math

import pytest

from capsubot_sim.model import CapsuleState, ModelParams


def test_defaults_are_table_1_and_derived_quantities_follow():
    params = ModelParams()
    assert params.as_dict() == {'M': 0.193, 'm': 0.074, 'c': 256.23, 'F0': 1.25, 'mu': 0.29, 'g': 9.81,
                                'nominal_voltage': 12.0, 'coil_time_constant': 0.0, 'force_exponent': 1.0,
                                'force_gradient': 0.0, 'stop_backward': 0.0, 'stop_forward': 0.0,
                                'restitution': 0.5, 'air_gap': 0.0, 'inductance_gap_share': 0.0}
    assert params.ideal and params.closed_form
    assert params.N == pytest.approx(0.29 * 0.267 * 9.81, rel=1e-15)
    assert params.omega == pytest.approx(math.sqrt(256.23 * 0.267 / (0.193 * 0.074)), rel=1e-15)
    assert params.omega == pytest.approx(69.2112, rel=1e-5)
    assert params.natural_period == pytest.approx(2 * math.pi / params.omega, rel=1e-15)
    assert params.velocity_scale == pytest.approx(1.25 * params.omega / 256.23, rel=1e-15)
    assert params.time_scale * params.omega == pytest.approx(1.0)


def test_replace_and_dict_round_trip():
    params = ModelParams().replace(mu=0.1, F0=2.0)
    assert (params.mu, params.F0, params.M) == (0.1, 2.0, 0.193)
    assert ModelParams.from_dict(params.as_dict()) == params
    assert ModelParams.from_dict({'c': 300}).c == 300.0
    with pytest.raises(ValueError, match=r"unknown model parameter\(s\) \['k'\]"):
        ModelParams.from_dict({'k': 1.0})
    with pytest.raises(ValueError, match='unknown'):
        ModelParams().replace(spring=1.0)


@pytest.mark.parametrize('field, value, message', [
    ('M', 0.0, r'M must be finite and > 0 kg, got 0\.0'),
    ('m', -0.1, r'm must be finite and > 0 kg'),
    ('c', math.nan, r'c must be finite and > 0 N/m, got nan'),
    ('g', math.inf, r'g must be finite and > 0 m/s\^2'),
    ('F0', -1.0, r'F0 must be finite and >= 0 N, got -1\.0'),
    ('mu', -0.01, r'mu must be finite and >= 0,'),
    ('M', 'heavy', r"M must be a real number, got 'heavy'"),
    ('mu', True, r'mu must be a real number'),
    ('nominal_voltage', 0.0, r'nominal_voltage must be finite and > 0 V, got 0\.0'),
    ('coil_time_constant', -1e-3, r'coil_time_constant must be finite and >= 0 s'),
    ('force_exponent', 0.0, r'force_exponent must be finite and > 0,'),
    ('force_gradient', math.inf, r'force_gradient must be finite \(1/m\), got inf'),
])
def test_invalid_parameters_name_the_field_and_range(field, value, message):
    with pytest.raises(ValueError, match=message):
        ModelParams(**{field: value})


def test_the_engine_follows_the_extension_fields():
    assert ModelParams(force_exponent=1.5).closed_form and not ModelParams(force_exponent=1.5).ideal
    assert not ModelParams(coil_time_constant=0.002).closed_form
    assert not ModelParams(force_gradient=-20.0).closed_form
    assert ModelParams(force_exponent=2.0).force_at_voltage(6.0) == pytest.approx(1.25 * 0.25, rel=1e-15)
    assert ModelParams().force_at_voltage(6.0) == 1.25 * 6.0 / 12.0


def test_zero_friction_and_zero_force_are_allowed():
    assert ModelParams(mu=0.0).N == 0.0
    assert ModelParams(F0=0.0).velocity_scale == 0.0


@pytest.mark.parametrize('kwargs, message', [
    ({'x': math.nan}, 'x must be a finite number'),
    ({'xi_dot': math.inf}, 'xi_dot must be a finite number'),
    ({'slip': 2}, 'slip must be -1, 0 or \\+1'),
    ({'x_dot': 0.1, 'slip': -1}, 'slip must be the sign of x_dot'),
    ({'x_dot': -0.1, 'slip': 0}, 'slip must be the sign of x_dot'),
    ({'current': math.nan}, 'current must be a finite number'),
])
def test_capsule_state_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CapsuleState(**kwargs)


def test_capsule_state_stuck_property():
    assert CapsuleState().stuck
    assert not CapsuleState(x_dot=0.2, slip=1).stuck
    assert not CapsuleState(slip=-1).stuck  # a slip that just began
