"""Benchmark: the electromechanical model (coil lag, force gradient), issue 12.

Steady-state V per (T, tau) point with the compiled integrator against scipy
solve_ivp (DOP853, rtol 1e-9, atol 1e-13, terminal events at every mode
switch and at the extrema they watch, period iteration from rest:
capsubot_sim.model.reference) on the same points, in the same run. The
accuracy yardsticks: the same reference at rtol 1e-12, and the integrator
with 4x its default steps per natural period. (The identification's speed is
bench/bench_identify.py's.)

Run: source env.sh && python bench/bench_model_family.py
Writes bench/results/model_family.json and prints a table.
"""
from __future__ import annotations

import os
import sys
import time

from _common import format_table, write_results
from capsubot_sim.model import ModelParams, steady_state
from capsubot_sim.model.reference import reference_steady_state

# A prototype-like solenoid: 2.5 ms coil lag, the force 25 %/cm stronger pulled in; friction and force off Table 1.
HIDDEN = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
POINTS = ((0.06, 0.3), (0.12, 0.65), (0.04, 0.5), (0.1, 0.2), (0.08, 0.8), (0.15, 0.45))
MODEL_REPEATS = 20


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


def main() -> int:
    rows, records = steady_state_rows()
    print(format_table(['T s', 'tau', 'model ms', 'solve_ivp s', 'speed-up', 'model err', 'ivp err',
                        'model vs 4x steps'], rows))
    print()
    model_mean = sum(r['model_time_s'] for r in records) / len(records)
    baseline_mean = sum(r['baseline_time_s'] for r in records) / len(records)
    print(f'mean per point: integrator {model_mean * 1e3:.2f} ms, solve_ivp {baseline_mean:.2f} s '
          f'({baseline_mean / model_mean:.0f}x); errors relative to solve_ivp at rtol 1e-12: integrator '
          f'{max(r["rel_error_model_vs_fine"] for r in records):.2g}, solve_ivp rtol 1e-9 '
          f'{max(r["rel_error_baseline_vs_fine"] for r in records):.2g}')
    path = write_results('model_family', {
        'model': HIDDEN.as_dict(),
        'baseline': 'scipy solve_ivp DOP853 rtol 1e-9 atol 1e-13 with mode-switch and extremum events, plain '
                    'period iteration from rest (capsubot_sim.model.reference)',
        'fine_reference': 'same at rtol 1e-12 atol 1e-15, iterated to a change below 1e-12',
        'steady_state': {'points': records, 'mean_model_time_s': model_mean,
                         'mean_baseline_time_s': baseline_mean, 'speedup': baseline_mean / model_mean},
    })
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
