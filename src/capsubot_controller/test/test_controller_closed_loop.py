"""Velocity measurement over whole PWM periods and the integral correction, on synthetic plants."""
import math

import numpy as np
import pytest

from capsubot_controller.closed_loop import IntegralCorrection, PeriodDither, VelocityEstimator, certainty_weight

PERIOD = 0.07  # s


def housing(t, velocity=0.01, ripple=0.002, period=PERIOD, phase=0.013):
    """Housing position (m): steady drift plus a T-periodic oscillation (as inside a PWM period)."""
    return velocity * t + ripple * np.sin(2 * math.pi * (t - phase) / period) ** 3


def test_measured_over_whole_periods_is_exact_despite_the_ripple():
    estimator = VelocityEstimator(window=1.0)
    estimator.set_schedule(PERIOD, start_time=0.013)
    for t in np.arange(0.0, 3.0, 0.001):
        estimator.add(t, housing(t))
    assert estimator.velocity() == pytest.approx(0.01, rel=1e-6)


def test_without_the_phase_the_ripple_biases_only_slightly():
    estimator = VelocityEstimator(window=1.0)
    estimator.set_schedule(PERIOD)
    for t in np.arange(0.0, 3.0, 0.0037):
        estimator.add(t, housing(t))
    # An arbitrary window end: the error is bounded by ripple amplitude / window.
    assert abs(estimator.velocity() - 0.01) <= 2 * 0.002 / 1.0


def test_nan_until_the_window_is_covered_and_after_reset():
    estimator = VelocityEstimator(window=0.5)
    assert math.isnan(estimator.velocity())
    estimator.set_schedule(0.05, start_time=0.0)
    for t in np.arange(0.0, 0.4, 0.002):
        estimator.add(t, 0.02 * t)
    assert math.isnan(estimator.velocity())
    for t in np.arange(0.4, 1.0, 0.002):
        estimator.add(t, 0.02 * t)
    assert estimator.velocity() == pytest.approx(0.02, rel=1e-9)
    estimator.reset(1.0)
    assert math.isnan(estimator.velocity())
    estimator.add(0.999, 5.0)  # older than the reset: ignored
    for t in np.arange(1.0, 1.6, 0.002):
        estimator.add(t, 0.02 - 0.03 * (t - 1.0))
    assert estimator.velocity() == pytest.approx(-0.03, rel=1e-9)


def test_out_of_order_and_non_finite_samples_are_dropped():
    estimator = VelocityEstimator(window=0.2)
    estimator.set_schedule(0.1, start_time=0.0)
    for t in np.arange(0.0, 0.5, 0.01):
        estimator.add(t, 0.01 * t)
        estimator.add(t - 0.005, 99.0)
        estimator.add(t + 0.001, math.nan)
    assert estimator.velocity() == pytest.approx(0.01, rel=1e-9)


@pytest.mark.parametrize('name, kwargs', [('window', {'window': 0.0}),
                                          ('window', {'window': math.inf})])
def test_invalid_window_rejected(name, kwargs):
    with pytest.raises(ValueError, match=name):
        VelocityEstimator(**kwargs)


def run_loop(plant_gain, command, *, seconds=30.0, reachable=(0.001, 0.03), gain=None,
             dt=0.05, settle=0.3):
    """A robot whose velocity is `plant_gain` times the map's target, with a first-order lag.

    Tracking at 500 Hz with a T-periodic ripple; control every `dt` s with
    the default gain. Returns (times, measured, targets) of the control ticks.
    """
    estimator = VelocityEstimator(window=1.0)
    estimator.set_schedule(PERIOD, start_time=0.0)
    correction = IntegralCorrection() if gain is None else IntegralCorrection(gain)
    position, velocity, target = 0.0, 0.0, command
    times, measured_log, target_log = [], [], []
    sample = 0.002
    t = 0.0
    for _ in range(int(seconds / dt)):
        for _ in range(int(round(dt / sample))):
            steady = plant_gain * target
            velocity += (steady - velocity) * sample / settle
            position += velocity * sample
            t += sample
            ripple = 0.001 * math.sin(2 * math.pi * t / PERIOD)
            estimator.add(t, position + ripple)
        measured = estimator.velocity()
        target = correction.update(command, measured, dt, reachable)
        times.append(t)
        measured_log.append(measured)
        target_log.append(target)
    return np.array(times), np.array(measured_log), np.array(target_log)


@pytest.mark.parametrize('plant_gain', [0.6, 1.0, 1.6, 2.0])
@pytest.mark.parametrize('command', [0.012, -0.012])
def test_closed_loop_reaches_the_command_on_a_mismatched_plant(plant_gain, command):
    times, measured, targets = run_loop(plant_gain, command)
    outside = np.flatnonzero(~(np.abs(measured - command) <= 0.03 * abs(command)))
    reached = times[outside[-1]] if outside.size else 0.0
    print(f'plant gain {plant_gain}: within 3 % from {reached:.1f} s on, final '
          f'{measured[-1]:+.5f} m/s for {command:+.5f}')
    assert reached < 20.0
    assert targets[-1] == pytest.approx(command / plant_gain, rel=0.01)


def test_anti_windup_clamps_the_target_to_the_reachable_range():
    # The plant is so slow that the command needs more than the fastest point.
    times, measured, targets = run_loop(0.3, 0.02)
    assert np.all(np.abs(targets) <= 0.03 + 1e-12)
    assert targets[-1] == pytest.approx(0.03)
    correction = IntegralCorrection(0.8)
    for _ in range(100):
        correction.update(0.02, 0.0, 0.05, (0.001, 0.03))
    assert correction.integral == pytest.approx((0.03 - 0.02) / 0.8)
    # Dropping the command: the clamped integral can unwind at once.
    assert correction.update(0.01, 0.01, 0.05, (0.001, 0.03)) <= 0.03


def test_integral_frozen_while_saturated_and_reset_on_direction_or_stop():
    correction = IntegralCorrection(0.8)
    for _ in range(10):
        correction.update(0.01, 0.005, 0.1, (0.001, 0.03))
    assert correction.integral > 0
    held = correction.integral
    assert correction.update(0.05, 0.0, 0.1, (0.001, 0.03)) == 0.05  # saturated: command as is
    assert correction.integral == held
    assert correction.update(-0.01, 0.02, 0.1, (0.001, 0.03)) != 0  # direction change: reset
    assert correction.integral == pytest.approx(-0.03 * 0.1)
    assert correction.update(0.0, 0.0, 0.1, (0.001, 0.03)) == 0.0
    assert correction.integral == 0.0


def test_nan_measurement_is_not_integrated():
    correction = IntegralCorrection(0.8)
    assert correction.update(0.01, math.nan, 0.1, (0.001, 0.03)) == 0.01
    assert correction.integral == 0.0


@pytest.mark.parametrize('fraction', [0.0, 0.1, 0.25, 0.5, 0.77, 1.0])
def test_dither_gives_the_share_of_periods_asked_for(fraction):
    dither = PeriodDither()
    decisions = []
    for index in range(200):
        first = dither.faster(index, fraction)
        assert dither.faster(index, fraction) == first  # re-asked in the same period
        decisions.append(first)
    running = np.cumsum(decisions) / np.arange(1, 201)
    counts = np.arange(1, 201)
    assert np.all(np.abs(running - fraction) <= 0.5 / counts + 1e-12)


def test_dither_follows_a_changing_share_and_resets():
    dither = PeriodDither()
    first = [dither.faster(i, 0.2) for i in range(50)]
    second = [dither.faster(i, 0.8) for i in range(50, 100)]
    assert sum(first) == 10 and abs(sum(second) - 40) <= 1
    dither.reset()
    assert dither.faster(100, 0.0) is False


def frames(seconds=3.0, rate=240.0, jitter=0.0, seed=0):
    """Camera frame times (s) at `rate` with Gaussian stamp jitter (s)."""
    times = np.arange(0.0, seconds, 1.0 / rate)
    return times + np.random.default_rng(seed).normal(0.0, jitter, len(times)) if jitter else times


def estimate_of(times, positions, period=PERIOD, phase=0.013, window=1.0, until=None):
    estimator = VelocityEstimator(window=window)
    estimator.set_schedule(period, start_time=phase)
    for t, x in zip(times, positions, strict=True):
        estimator.add(float(t), float(x))
    return estimator.estimate(until)


def test_jittered_stamps_give_the_time_weighted_mean_and_an_uncertainty_that_covers_it():
    times = np.sort(frames(jitter=0.0005))
    estimate = estimate_of(times, housing(times))
    assert estimate.measured and estimate.problem == ''
    assert abs(estimate.velocity - 0.01) <= 3 * estimate.uncertainty
    assert estimate.velocity == pytest.approx(0.01, rel=2e-3)
    assert 0 < estimate.uncertainty < 0.02 * 0.01  # conservative: a 2 mm ripple, 145 m/s^2


def burst_losses(times, share_of_period, period=PERIOD, phase=0.013):
    """Drop the frames in the middle `share_of_period` of every period."""
    inside = ((times - phase) / period) % 1.0
    return np.abs(inside - 0.5) >= share_of_period / 2


@pytest.mark.parametrize('share', [0.1, 0.15, 0.18])  # the gap: share * T + a frame interval
def test_bursts_up_to_a_quarter_period_keep_the_estimate_within_its_uncertainty(share):
    times = frames()
    complete = estimate_of(times, housing(times))
    kept = burst_losses(times, share)
    gappy = estimate_of(times[kept], housing(times[kept]))
    assert gappy.measured, gappy.problem
    assert gappy.uncertainty > complete.uncertainty
    assert abs(gappy.velocity - 0.01) <= 2 * gappy.uncertainty
    assert gappy.velocity == pytest.approx(0.01, rel=0.03)


def test_a_burst_longer_than_a_quarter_period_in_every_period_is_nan_with_the_reason():
    times = frames()
    kept = burst_losses(times, 0.35)
    estimate = estimate_of(times[kept], housing(times[kept]))
    assert math.isnan(estimate.velocity) and math.isnan(estimate.uncertainty)
    assert 'gap of' in estimate.problem and 'quarter of the period' in estimate.problem


def test_a_long_gap_in_the_last_periods_moves_the_window_back():
    times = frames()
    last_boundary = 0.013 + math.floor((times[-1] - 0.013) / PERIOD) * PERIOD
    kept = ~((last_boundary - 0.9 * PERIOD < times) & (times < last_boundary - 0.1 * PERIOD))
    estimate = estimate_of(times[kept], housing(times[kept]))
    assert estimate.measured
    assert estimate.velocity == pytest.approx(0.01, rel=2e-3)


@pytest.mark.parametrize('lost, measured', [(0.4, True), (0.7, False)])
def test_up_to_half_of_the_frames_may_be_missing(lost, measured):
    # 1 kHz frames, a share `lost` of them lost at random (a decimation by a whole number
    # would only be a slower camera).
    times = np.arange(0.0, 3.0, 0.001)
    times = times[np.random.default_rng(3).random(len(times)) >= lost]
    estimate = estimate_of(times, housing(times), window=0.3)
    assert estimate.measured is measured, estimate.problem
    if measured:
        assert estimate.velocity == pytest.approx(0.01, rel=0.01)
    else:
        assert 'frames in a period' in estimate.problem


def test_random_losses_and_noise_stay_within_a_few_uncertainties():
    errors, uncertainties = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        times = frames(jitter=0.0002, seed=seed)
        times = np.sort(times[rng.random(len(times)) >= 0.3])  # 30 % of the frames lost
        positions = housing(times) + rng.normal(0.0, 0.0002, len(times))  # 0.2 mm noise
        estimate = estimate_of(times, positions)
        assert estimate.measured, estimate.problem
        errors.append(estimate.velocity - 0.01)
        uncertainties.append(estimate.uncertainty)
    errors, uncertainties = np.array(errors), np.array(uncertainties)
    assert np.all(np.abs(errors) <= 3 * uncertainties)
    # The uncertainty is of the size of the scatter, not an arbitrary bound.
    assert 0.5 < np.mean(uncertainties) / np.sqrt(np.mean(errors ** 2)) < 5


def test_samples_after_until_are_not_used():
    times = frames()
    positions = housing(times)
    positions[times > 2.5] += 1.0  # a jump the estimate at 2.5 s must not see
    at = estimate_of(times, positions, until=2.5)
    assert at.velocity == pytest.approx(0.01, rel=2e-3)
    assert not math.isclose(estimate_of(times, positions).velocity, 0.01, rel_tol=0.1)


def test_without_a_period_or_samples_the_estimate_says_why():
    estimator = VelocityEstimator()
    assert estimator.estimate().problem == 'no PWM period known yet'
    estimator.set_schedule(PERIOD)
    assert 'fewer than 3' in estimator.estimate().problem
    for t in np.arange(0.0, 0.5, 0.01):
        estimator.add(t, 0.01 * t)
    assert 'less than the window' in estimator.estimate().problem


def test_the_integral_weights_the_error_by_the_certainty_of_the_measurement():
    assert certainty_weight(0.0, 0.01) == 1.0
    assert certainty_weight(0.03 * 0.01, 0.01) == pytest.approx(0.5)
    assert certainty_weight(math.nan, 0.01) == 0.0
    exact, uncertain = IntegralCorrection(0.5), IntegralCorrection(0.5)
    exact.update(0.01, 0.008, 0.1, (0.001, 0.03))
    uncertain.update(0.01, 0.008, 0.1, (0.001, 0.03), uncertainty=0.03 * 0.01)
    assert exact.integral == pytest.approx(0.002 * 0.1)
    assert uncertain.integral == pytest.approx(exact.integral / 2)
