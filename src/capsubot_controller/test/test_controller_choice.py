"""Choosing (T, tau) for a commanded velocity on the hand-made map (see controller_maps.py)."""
import math
import random

import numpy as np
import pytest

from capsubot_controller.choice import VelocityChooser
from controller_maps import small_map


@pytest.fixture
def chooser():
    return VelocityChooser(small_map(), tolerance=0.0, hysteresis=0.0)


def test_sign_of_the_chosen_point_follows_the_command(chooser):
    for command in (0.001, 0.012, 0.025, 0.2):
        assert chooser.choose(command).predicted_velocity > 0
    for command in (-0.001, -0.012, -0.025, -0.2):
        assert chooser.choose(command).predicted_velocity < 0


def test_nearest_point_is_chosen(chooser):
    choice = chooser.choose(0.019)
    assert (choice.index, choice.period_steps, choice.on_steps) == (3, 4, 1)
    assert math.isclose(choice.period, 0.04) and math.isclose(choice.duty, 0.25)
    assert choice.predicted_velocity == 0.0200 and not choice.saturated and not choice.stopped
    assert chooser.choose(-0.019).index == 5
    assert chooser.choose(0.01005).index == 1  # 0.0100 is nearer than 0.0102


def test_unconverged_point_is_never_chosen(chooser):
    # (5, 3) says -0.05 m/s but did not converge: the fastest backward point is -0.02.
    for command in (-0.05, -0.049, -0.03):
        choice = chooser.choose(command)
        assert choice.index == 5 and choice.predicted_velocity == -0.0200


def test_energy_breaks_ties_between_near_equal_points():
    tolerant = VelocityChooser(small_map(), tolerance=1e-3, hysteresis=0.0)
    # 0.0100 (5 J/m) and 0.0102 (3 J/m) are both within 1 mm/s: the cheaper wins.
    assert tolerant.choose(0.01005).index == 6
    assert tolerant.choose(-0.01005).index == 9


def test_energies_equal_up_to_round_off_leave_the_choice_to_the_nearest_velocity():
    # Many real points cost exactly N = mu (M + m) g per metre, up to round-off.
    energy = list(small_map().energy_per_metre)
    energy[1], energy[6] = 3.0 * (1 + 1e-12), 3.0
    def tied():
        return VelocityChooser(small_map(energy=energy), tolerance=1e-3, hysteresis=0.0)
    assert tied().choose(0.01005).index == 1  # 0.0100 is nearer than 0.0102
    assert tied().choose(0.01015).index == 6
    staying = tied()
    staying.choose(0.01005)
    assert staying.choose(0.01015).index == 1  # among equals, the current point stays


def test_saturation_flags_and_onset_once_per_episode(chooser):
    first = chooser.choose(0.05)
    assert first.index == 7 and first.predicted_velocity == 0.0300
    assert first.saturated and first.saturation_onset and 'saturated' in first.message
    second = chooser.choose(0.06)
    assert second.saturated and not second.saturation_onset and second.index == 7
    assert not chooser.choose(0.02).saturated
    assert chooser.choose(0.04).saturation_onset  # a new episode
    backward = chooser.choose(-1.0)
    assert backward.saturated and backward.predicted_velocity == -0.0200


def test_hysteresis_keeps_the_point_under_command_noise():
    commands = [0.0148, 0.0156] * 10
    plain = VelocityChooser(small_map(), tolerance=0.0, hysteresis=0.0)
    chosen_plain = [plain.choose(v).index for v in commands]
    assert len(set(chosen_plain)) == 2  # without hysteresis the choice chatters
    steady = VelocityChooser(small_map(), tolerance=0.0, hysteresis=0.006)
    assert len({steady.choose(v).index for v in commands}) == 1
    fresh = VelocityChooser(small_map(), tolerance=0.0, hysteresis=0.006)
    random.seed(1)
    noisy = [0.020 + random.uniform(-0.004, 0.004) for _ in range(100)]
    assert {fresh.choose(v).index for v in noisy} == {3}


def test_hysteresis_lets_go_beyond_the_band():
    steady = VelocityChooser(small_map(), tolerance=0.0, hysteresis=0.006)
    assert steady.choose(0.020).index == 3
    assert steady.choose(0.024).index == 3   # 4 mm/s off, inside the band
    assert steady.choose(0.027).index == 7   # 7 mm/s off: re-chosen
    assert steady.choose(-0.020).index == 5  # never keeps a point of the other sign


def test_fixed_period_policy_varies_only_the_duty():
    fixed = VelocityChooser(small_map(), policy='fixed_period', tolerance=0.0, hysteresis=0.0)
    assert math.isclose(fixed.fixed_period, 0.05)
    choices = [fixed.choose(v) for v in (0.005, 0.02, 0.03, 0.1, -0.005, -0.02, -0.1)]
    assert {c.period_steps for c in choices} == {5}
    assert [c.index for c in choices] == [6, 6, 7, 7, 9, 9, 9]
    assert choices[-1].saturated and choices[-1].predicted_velocity == -0.0102
    assert fixed.reachable(-1) == (0.0102, 0.0102)
    assert fixed.reachable(+1) == (0.0102, 0.0300)


def test_zero_stops_with_a_valid_period(chooser):
    chooser.choose(0.02)
    stop = chooser.choose(0.0)
    assert stop.stopped and stop.predicted_velocity == 0.0 and stop.index is None
    assert math.isclose(stop.period, 0.04) and 0 < stop.duty < 1
    fresh = VelocityChooser(small_map()).choose(0.0)
    assert fresh.stopped and math.isclose(fresh.period, 0.05)  # fastest forward point's T


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, '0.1', None, True])
def test_non_finite_or_non_numeric_command_is_rejected(chooser, bad):
    chooser.choose(0.02)
    with pytest.raises(ValueError, match='commanded velocity'):
        chooser.choose(bad)
    assert chooser.current == 3  # nothing changed


def test_direction_without_points_stops_with_a_reason():
    forward_only = small_map(velocity=[abs(v) for v in small_map().velocity])
    chooser = VelocityChooser(forward_only)
    choice = chooser.choose(-0.01)
    assert choice.stopped and 'backward' in choice.message


@pytest.mark.parametrize('field, kwargs', [
    ('policy', {'policy': 'fastest'}),
    ('tolerance', {'tolerance': -1e-3}),
    ('hysteresis', {'hysteresis': math.nan}),
])
def test_invalid_settings_are_rejected(field, kwargs):
    with pytest.raises(ValueError, match=field):
        VelocityChooser(small_map(), **kwargs)


def test_blend_interpolates_along_the_fixed_period_flank():
    chooser = VelocityChooser(small_map())
    assert list(chooser.flank(+1)) == [6, 7] and list(chooser.flank(-1)) == [9]
    assert chooser.flank_reachable(+1) == (0.0102, 0.0300)
    blend = chooser.blend(0.02)
    assert (blend.slower.index, blend.faster.index) == (6, 7)
    assert blend.fraction == pytest.approx((0.02 - 0.0102) / (0.0300 - 0.0102))
    assert blend.predicted_velocity == pytest.approx(0.02) and not blend.saturated
    low = chooser.blend(0.005)
    assert (low.slower.index, low.faster.index, low.fraction) == (6, 6, 0.0)
    high = chooser.blend(0.05)
    assert (high.faster.index, high.fraction) == (7, 1.0)
    assert type(high.saturated) is bool  # message fields take Python bools only
    assert high.saturated and high.saturation_onset and 'saturated' in high.message
    assert not chooser.blend(0.06).saturation_onset
    backward = chooser.blend(-0.02)
    assert backward.faster.index == 9 and backward.saturated
    with pytest.raises(ValueError, match='nonzero'):
        chooser.blend(0.0)
    with pytest.raises(ValueError, match='finite'):
        chooser.blend(math.nan)


def test_flank_of_a_model_map_is_monotone_and_spans_the_speeds():
    from capsubot_controller.velocity_map import MapGrid, build

    built = build(grid=MapGrid(period_min=0.118, period_max=0.132, step=0.001))
    chooser = VelocityChooser(built)
    fastest = float(np.nanmax(np.abs(built.velocity)))
    for direction in (+1, -1):
        flank = chooser.flank(direction)
        speeds = direction * built.velocity[flank]
        assert np.all(np.diff(speeds) > 0) and np.all(speeds > 0)
        assert np.all(built.period_steps[flank] == chooser.fixed_period_steps)
        assert speeds[-1] == pytest.approx(fastest) and speeds[0] < 0.1 * fastest
        on_steps = built.on_steps[flank]
        assert np.all(np.abs(np.diff(on_steps)) == 1)  # neighbouring duties, one side of the peak
        for target in np.linspace(speeds[0], speeds[-1], 7):
            blend = chooser.blend(direction * target)
            assert blend.predicted_velocity == pytest.approx(direction * target)
            assert abs(blend.faster.on_steps - blend.slower.on_steps) <= 1



def test_a_command_below_the_slowest_point_is_reported_not_silently_exceeded(chooser):
    slowest = chooser.choose(1e-9).predicted_velocity
    assert slowest > 0
    choice = chooser.choose(slowest / 10)
    assert choice.predicted_velocity == slowest
    assert 'below the slowest forward point' in choice.message
    assert 'below' not in chooser.choose(0.019).message
