"""Benchmark: the electromechanical model (coil lag, force gradient) and its identification (issue 12).

1. Steady-state V per (T, tau) point with the compiled integrator against scipy
   solve_ivp (DOP853, rtol 1e-9, atol 1e-13, terminal events at every mode
   switch and at the extrema they watch, period iteration from rest:
   capsubot_sim.model.reference) on the same points, in the same run. The
   accuracy yardsticks: the same reference at rtol 1e-12, and the integrator
   with 4x its default steps per natural period.
2. Identification of 4 parameters (mu, F0, coil_time_constant,
   force_gradient) from 60 synthetic points (the design and 1 % noise of
   the acceptance test), jobs = 2; goal <= 60 s. The baseline of the same run
   is one evaluation of the model at all 60 points from rest (the fit's unit
   of work, which it does warm-started from the previous evaluation).

Run: source env.sh && python bench/bench_model_family.py
Writes bench/results/model_family.json and prints a table.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from _common import format_table, write_results
from capsubot_calibration.identify import identify, predict
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams, steady_state
from capsubot_sim.model.reference import reference_steady_state

# A prototype-like solenoid: 2.5 ms coil lag, the force 25 %/cm stronger pulled in; friction and force off Table 1.
HIDDEN = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
FIT = ('mu', 'F0', 'coil_time_constant', 'force_gradient')
POINTS = ((0.06, 0.3), (0.12, 0.65), (0.04, 0.5), (0.1, 0.2), (0.08, 0.8), (0.15, 0.45))
MODEL_REPEATS = 20
GOAL_IDENTIFY_S = 60.0


def cpu_time() -> float:
    """CPU seconds of this process and its finished children (the load-independent cost)."""
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


def timed(function):
    wall, cpu = time.perf_counter(), cpu_time()
    result = function()
    return time.perf_counter() - wall, cpu_time() - cpu, result


def steady_state_rows():
    steady_state(HIDDEN, 0.05, 0.3)  # load the compiled kernels before timing
    rows, records = [], []
    for period, duty in POINTS:
        wall, _, runs = timed(lambda period=period, duty=duty: [steady_state(HIDDEN, period, duty)
                                                                for _ in range(MODEL_REPEATS)])
        model = runs[-1]
        model_s = wall / MODEL_REPEATS
        fine_model = steady_state(HIDDEN, period, duty, steps_per_period=240)
        baseline_s, _, baseline = timed(lambda period=period, duty=duty: reference_steady_state(HIDDEN, period, duty))
        fine = reference_steady_state(HIDDEN, period, duty, tol=1e-12, rtol=1e-12, atol=1e-15)
        scale = abs(fine.velocity)
        record = {
            'period_s': period, 'duty': duty, 'model_time_s': model_s, 'model_periods': model.periods,
            'model_velocity_mps': model.velocity, 'baseline_time_s': baseline_s,
            'baseline_periods': baseline.periods, 'baseline_velocity_mps': baseline.velocity,
            'fine_velocity_mps': fine.velocity, 'speedup': baseline_s / model_s,
            'rel_error_model_vs_fine': abs(model.velocity - fine.velocity) / scale,
            'rel_error_baseline_vs_fine': abs(baseline.velocity - fine.velocity) / scale,
            'rel_error_model_vs_4x_steps': abs(model.velocity - fine_model.velocity) / scale,
        }
        records.append(record)
        rows.append([period, duty, model_s * 1e3, baseline_s, record['speedup'],
                     record['rel_error_model_vs_fine'], record['rel_error_baseline_vs_fine'],
                     record['rel_error_model_vs_4x_steps']])
    return rows, records


def identification_record():
    rng = np.random.default_rng(2024)
    period, duty = [], []
    for fixed in (0.06, 0.11):
        period += [fixed] * 11
        duty += list(np.linspace(0.1, 0.9, 11))
    for fixed in (0.3, 0.7):
        period += list(np.linspace(0.03, 0.15, 13))
        duty += [fixed] * 13
    period += list(rng.uniform(0.03, 0.15, 12))
    duty += list(rng.uniform(0.1, 0.9, 12))
    period, duty = np.array(period), np.array(duty)
    blank = MeasuredPoints(period, duty, np.full(period.size, 12.0), np.zeros(period.size),
                           np.full(period.size, np.nan), ('synthetic',) * period.size)
    velocity, _, _ = predict(HIDDEN, blank)
    sigma = 0.01 * np.maximum(np.abs(velocity), 0.1 * np.abs(velocity).max())
    points = MeasuredPoints(period, duty, blank.amplitude, velocity + sigma * rng.standard_normal(period.size),
                            sigma, blank.origin)
    evaluation_s, _, _ = timed(lambda: predict(HIDDEN, points))  # from rest, without the fit's warm starts
    wall, cpu, result = timed(lambda: identify(points, FIT, ModelParams(), jobs=2))
    errors = {name: (result.values[name] - getattr(HIDDEN, name)) / getattr(HIDDEN, name) for name in FIT}
    return {
        'points': len(points), 'parameters': list(FIT), 'jobs': 2, 'wall_s': wall, 'cpu_s': cpu,
        'goal_s': GOAL_IDENTIFY_S, 'meets_goal': wall <= GOAL_IDENTIFY_S, 'model_evaluations': result.evaluations,
        'one_cold_evaluation_s': evaluation_s, 'relative_errors': errors,
        'ci95': {name: list(result.ci95[name]) for name in FIT}, 'not_identifiable': result.not_identifiable,
        'chi2_reduced': result.chi2_reduced,
    }


def main() -> int:
    rows, records = steady_state_rows()
    identification = identification_record()
    print(format_table(['T s', 'tau', 'model ms', 'solve_ivp s', 'speed-up', 'model err', 'ivp err',
                        'model vs 4x steps'], rows))
    print()
    model_mean = sum(r['model_time_s'] for r in records) / len(records)
    baseline_mean = sum(r['baseline_time_s'] for r in records) / len(records)
    print(f'mean per point: integrator {model_mean * 1e3:.2f} ms, solve_ivp {baseline_mean:.2f} s '
          f'({baseline_mean / model_mean:.0f}x); errors relative to solve_ivp at rtol 1e-12: integrator '
          f'{max(r["rel_error_model_vs_fine"] for r in records):.2g}, solve_ivp rtol 1e-9 '
          f'{max(r["rel_error_baseline_vs_fine"] for r in records):.2g}')
    errors = ', '.join(f'{name} {100 * value:+.2f} %' for name, value in identification['relative_errors'].items())
    print(f"identification of {len(FIT)} parameters from {identification['points']} points, jobs 2: "
          f"{identification['wall_s']:.1f} s wall, {identification['cpu_s']:.1f} s CPU, "
          f"{identification['model_evaluations']} evaluations of all points (one: "
          f"{identification['one_cold_evaluation_s']:.2f} s from rest); goal <= {GOAL_IDENTIFY_S:g} s: "
          f"{'yes' if identification['meets_goal'] else 'NO'}; errors {errors}")
    path = write_results('model_family', {
        'model': HIDDEN.as_dict(),
        'baseline': 'scipy solve_ivp DOP853 rtol 1e-9 atol 1e-13 with mode-switch and extremum events, plain '
                    'period iteration from rest (capsubot_sim.model.reference)',
        'fine_reference': 'same at rtol 1e-12 atol 1e-15, iterated to a change below 1e-12',
        'steady_state': {'points': records, 'mean_model_time_s': model_mean,
                         'mean_baseline_time_s': baseline_mean, 'speedup': baseline_mean / model_mean},
        'identification': identification,
    })
    print(f'wrote {path}')
    return 0 if identification['meets_goal'] else 1


if __name__ == '__main__':
    sys.exit(main())
