"""Quantisation of PWM commands onto the supply's step grid, and period boundaries."""
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from capsubot_driver.schedule import next_boundary_ns, quantise, round_half_up, run_lengths, step_to_ns


@pytest.mark.parametrize('value, expected', [
    (0.5, 1), (1.5, 2), (2.4999, 2), (59.99999999999999, 60), (60.49999999999999, 61),
    (60.50000000000001, 61), (0.0, 0), (0.4999999999, 1), (0.499, 0)])
def test_round_half_up_snaps_float_noise_and_rounds_ties_up(value, expected):
    assert round_half_up(value) == expected


def test_paper_periods_are_whole_milliseconds():
    """T = 60 ms and 100 ms, tau = 0.70 (paper Figs. 5, 6): exact on the 1 ms grid."""
    for period, steps, on in ((0.06, 60, 42), (0.1, 100, 70)):
        pwm = quantise(period, 0.7, 12.0)
        assert (pwm.period_steps, pwm.on_steps) == (steps, on)
        assert pwm.period == pytest.approx(period, abs=1e-15)
        assert pwm.duty == pytest.approx(0.7, abs=1e-15)
        assert len(pwm.voltages()) == steps
        assert pwm.voltages()[:on] == [12.0] * on and pwm.voltages()[on:] == [0.0] * (steps - on)


def test_period_not_a_whole_number_of_steps_rounds_to_nearest_and_reports_it():
    assert quantise(0.0604, 0.5, 1.0).period_steps == 60
    assert quantise(0.0605, 0.5, 1.0).period_steps == 61  # tie rounds up
    pwm = quantise(0.0606, 0.5, 1.0)
    assert pwm.period_steps == 61
    assert pwm.period == pytest.approx(0.061)
    assert pwm.requested_period == 0.0606
    # duty is taken of the achieved period: 0.5 * 61 = 30.5 -> 31 on-steps.
    assert pwm.on_steps == 31 and pwm.duty == pytest.approx(31 / 61)


def test_period_under_two_steps_is_an_error_naming_the_field():
    with pytest.raises(ValueError, match=r'period 0\.0014 s rounds to 1 step.*at least 2 steps'):
        quantise(0.0014, 0.5, 1.0)
    assert quantise(0.0015, 0.5, 1.0).period_steps == 2


def test_duty_near_zero_rounds_to_one_step_or_is_rejected():
    pwm = quantise(0.06, 0.5 / 60, 1.0)  # exactly half a step: rounds up to one step
    assert pwm.on_steps == 1
    with pytest.raises(ValueError, match=r'duty 0\.008 rounds to no pulse.*\[0\.00833333, 0\.991667\)'):
        quantise(0.06, 0.008, 1.0)


def test_duty_near_one_keeps_an_off_step_or_is_rejected():
    assert quantise(0.06, 0.99, 1.0).on_steps == 59
    with pytest.raises(ValueError, match='rounds to no off-time'):
        quantise(0.06, 59.5 / 60, 1.0)
    with pytest.raises(ValueError, match='rounds to no off-time'):
        quantise(0.06, 0.995, 1.0)


@pytest.mark.parametrize('field, args', [
    ('period', (0.0, 0.5, 1.0)), ('period', (math.nan, 0.5, 1.0)), ('duty', (0.06, 0.0, 1.0)),
    ('duty', (0.06, 1.0, 1.0)), ('amplitude', (0.06, 0.5, -1.0)), ('amplitude', (0.06, 0.5, math.inf))])
def test_invalid_fields_are_named(field, args):
    with pytest.raises(ValueError, match=field):
        quantise(*args)


def test_changed_step_changes_the_grid():
    coarse = quantise(0.06, 0.7, 5.0, step=0.002)
    assert (coarse.period_steps, coarse.on_steps, coarse.step_ns) == (30, 21, 2_000_000)
    fine = quantise(0.06, 0.7, 5.0, step=0.0005)
    assert (fine.period_steps, fine.on_steps) == (120, 84)
    odd = quantise(0.0605, 0.3, 5.0, step=0.0025)  # 24.2 steps -> 24, 60 ms
    assert odd.period_steps == 24 and odd.period == pytest.approx(0.06)
    assert odd.on_steps == 7  # 7.2 -> 7
    with pytest.raises(ValueError, match='at least 2 steps'):
        quantise(0.06, 0.5, 1.0, step=0.05)


def test_step_must_be_whole_nanoseconds():
    assert step_to_ns(0.001) == 1_000_000
    with pytest.raises(ValueError, match='whole number of nanoseconds'):
        step_to_ns(1.5e-10)
    with pytest.raises(ValueError, match='positive'):
        step_to_ns(0.0)


@given(period=st.floats(0.002, 2.0), duty=st.floats(0.001, 0.999),
       step=st.sampled_from([0.001, 0.0005, 0.002, 0.0001]))
def test_quantisation_error_is_at_most_half_a_step(period, duty, step):
    try:
        pwm = quantise(period, duty, 1.0, step)
    except ValueError as error:
        assert 'no pulse' in str(error) or 'no off-time' in str(error) or 'at least 2' in str(error)
        return
    assert abs(pwm.period - period) <= step / 2 + 1e-12
    assert abs(pwm.on_steps - duty * pwm.period_steps) <= 0.5 + 1e-9
    assert 1 <= pwm.on_steps <= pwm.period_steps - 1
    assert pwm.period_ns == pwm.period_steps * step_to_ns(step)


def test_next_boundary_is_the_first_boundary_at_or_after_the_earliest_time():
    start, period = 1_000_000_000, 60_000_000
    assert next_boundary_ns(start, period, start - 5) == start
    assert next_boundary_ns(start, period, start) == start
    assert next_boundary_ns(start, period, start + 1) == start + period
    assert next_boundary_ns(start, period, start + period) == start + period
    assert next_boundary_ns(start, period, start + 3 * period - 1) == start + 3 * period


def test_boundaries_far_away_do_not_drift():
    """A day of 60 ms periods later the boundary is still an exact multiple (integer ns)."""
    start, period = 1_700_000_000_123_456_789, 60_000_000
    later = start + 86_400 * 1_000_000_000 + 7
    boundary = next_boundary_ns(start, period, later)
    assert (boundary - start) % period == 0
    assert 0 <= boundary - later < period


def test_run_lengths_compresses_a_pwm_into_two_steps():
    pwm = quantise(0.06, 0.7, 12.0)
    assert run_lengths(pwm.voltages()) == [(12.0, 42), (0.0, 18)]
    assert run_lengths([]) == []
