"""Benchmark: steady-state velocity per point, exact model vs a scipy solve_ivp baseline.

Both solve the same PWM points in the same run. The baseline integrates each
friction mode with solve_ivp (DOP853, rtol 1e-9, atol 1e-13, terminal events
at the mode switches) period after period from rest until the state at the
period boundary settles (capsubot_sim.model.reference). A second baseline
run at rtol 1e-12 (iterated until the period-to-period change is below
1e-13) serves as the accuracy yardstick for both. Also times
steady_state_grid on the full default map grid (periods 20..200 ms on a 1 ms
grid, every whole number of 1 ms on-steps).

Run: source env.sh && python bench/bench_steady_state.py
Writes bench/results/steady_state.json and prints a table.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from _common import format_table, time_call, write_results
from capsubot_sim.model import ModelParams, pwm_grid, steady_state, steady_state_grid
from capsubot_sim.model.reference import reference_steady_state

# (omega*T / 2 pi, duty): stick-dominated and slip-dominated points.
POINTS = ((0.66, 0.3), (0.5, 0.8), (1.10, 0.3), (1.5, 0.2), (2.2, 0.6), (0.9, 0.45))
MODEL_REPEATS = 200


def main() -> int:
    params = ModelParams()
    steady_state(params, 0.05, 0.3)  # load the compiled kernel before timing
    rows = []
    records = []
    for omega_t_2pi, duty in POINTS:
        period = omega_t_2pi * params.natural_period
        loop_time, model_runs = time_call(lambda period=period, duty=duty: [steady_state(params, period, duty)
                                                                            for _ in range(MODEL_REPEATS)])
        model_time = loop_time / MODEL_REPEATS
        model = model_runs[-1]
        baseline_time, baseline = time_call(
            lambda period=period, duty=duty: reference_steady_state(params, period, duty))
        fine = reference_steady_state(params, period, duty, tol=1e-13, rtol=1e-12, atol=1e-15)
        scale = params.velocity_scale
        record = {
            'omega_T_2pi': omega_t_2pi, 'period_s': period, 'duty': duty,
            'stuck_fraction': model.stuck_time / model.period,
            'model_time_s': model_time, 'model_velocity_mps': model.velocity, 'model_method': model.method,
            'model_periods': model.periods, 'model_residual': model.residual,
            'baseline_time_s': baseline_time, 'baseline_velocity_mps': baseline.velocity,
            'baseline_periods': baseline.periods, 'baseline_converged': baseline.converged,
            'fine_velocity_mps': fine.velocity,
            'speedup': baseline_time / model_time,
            'abs_dv_model_baseline_mps': abs(model.velocity - baseline.velocity),
            'abs_dv_model_fine_dimensionless': abs(model.velocity - fine.velocity) / scale,
            'abs_dv_baseline_fine_dimensionless': abs(baseline.velocity - fine.velocity) / scale,
        }
        records.append(record)
        rows.append([omega_t_2pi, duty, record['stuck_fraction'], model_time * 1e6, baseline_time * 1e3,
                     record['speedup'], record['abs_dv_model_baseline_mps'],
                     record['abs_dv_model_fine_dimensionless'], record['abs_dv_baseline_fine_dimensionless']])

    periods, duties = pwm_grid()
    steady_state_grid(params, periods[:4], duties[:4])
    grid_times = {}
    for jobs in (1, 2):
        grid_times[jobs], grid = time_call(lambda jobs=jobs: steady_state_grid(params, periods, duties, jobs=jobs))
    model_total = sum(r['model_time_s'] for r in records)
    baseline_total = sum(r['baseline_time_s'] for r in records)
    summary = {
        'model_time_per_point_s': model_total / len(records),
        'baseline_time_per_point_s': baseline_total / len(records),
        'speedup': baseline_total / model_total,
        'max_abs_dv_model_baseline_mps': max(r['abs_dv_model_baseline_mps'] for r in records),
        'max_abs_dv_model_fine_dimensionless': max(r['abs_dv_model_fine_dimensionless'] for r in records),
        'max_abs_dv_baseline_fine_dimensionless': max(r['abs_dv_baseline_fine_dimensionless'] for r in records),
        'grid_points': int(periods.size),
        'grid_time_jobs1_s': grid_times[1],
        'grid_time_jobs2_s': grid_times[2],
        'grid_converged_fraction': float(np.mean(grid.converged)),
        'grid_max_residual': float(np.max(grid.residual[grid.converged])),
    }
    print(format_table(
        ['wT/2pi', 'tau', 'stuck', 'model us', 'solve_ivp ms', 'speed-up', '|dV| m/s',
         '|dV|model-fine', '|dV|ivp-fine'], rows))
    print()
    print(f"mean per point: model {summary['model_time_per_point_s'] * 1e6:.1f} us, solve_ivp "
          f"{summary['baseline_time_per_point_s'] * 1e3:.1f} ms, ratio {summary['speedup']:.3g}x; "
          f"max |dV| model vs solve_ivp {summary['max_abs_dv_model_baseline_mps']:.3g} m/s")
    print(f"accuracy vs solve_ivp at rtol 1e-12 (dimensionless V): model "
          f"{summary['max_abs_dv_model_fine_dimensionless']:.3g}, solve_ivp rtol 1e-9 "
          f"{summary['max_abs_dv_baseline_fine_dimensionless']:.3g}")
    print(f"full default grid ({summary['grid_points']} points): jobs=1 {grid_times[1]:.2f} s, "
          f"jobs=2 {grid_times[2]:.2f} s, converged {summary['grid_converged_fraction']:.4f}")
    path = write_results('steady_state', {
        'baseline': 'scipy solve_ivp DOP853 rtol 1e-9 atol 1e-13 with mode-switch events, plain period iteration',
        'fine_reference': 'same at rtol 1e-12 atol 1e-15, iterated to a change below 1e-13',
        'summary': summary, 'points': records})
    print(f'wrote {path}')
    # Exit status: the goal, at least 100x faster at equal or better accuracy.
    fast = math.isfinite(summary['speedup']) and summary['speedup'] >= 100.0
    accurate = summary['max_abs_dv_model_fine_dimensionless'] <= summary['max_abs_dv_baseline_fine_dimensionless']
    return 0 if fast and accurate else 1


if __name__ == '__main__':
    sys.exit(main())
