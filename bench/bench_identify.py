"""Benchmark: identification with its global stage (issue 18).

The data: the 60 points of the sweep `lag_negative_gradient` of the
acceptance tests (src/capsubot_calibration/test/data/lab_sweeps: a coil lag
of 4 ms and a force gradient of -40 1/m, simulated by an independent
fixed-step integrator, 1 % noise; the issue's case A).

1. The fit of mu, F0, coil_time_constant and force_gradient from Table 1
   with the global stage (a Sobol design of 64 points, then local least
   squares from the best starts), jobs = 2: goal <= 60 s on this 2-core
   machine. The baseline of the same run: one evaluation of the model at
   all 60 points from rest, the unit of the fit's work (it does most of them
   warm-started).
2. The same data with --fit auto (forward selection), for its cost.

Both report wall and CPU seconds (this process and its workers: the
load-independent cost), model evaluations, the verdict, and each parameter's
error against the truth with its 95 % interval. The machine may be shared:
the 1-minute load average before and after each fit is recorded beside the
wall time.

Run: source env.sh && python bench/bench_identify.py
Writes bench/results/identify.json and prints a table.
"""
from __future__ import annotations

import json
import os
import pathlib
import sys
import time

from _common import format_table, write_results
from capsubot_calibration.identify import identify, predict
from capsubot_calibration.points import read_points_csv
from capsubot_sim.model import ModelParams

DATA = pathlib.Path(__file__).resolve().parent.parent / 'src' / 'capsubot_calibration' / 'test' / 'data' / 'lab_sweeps'
SWEEP = 'lag_negative_gradient'
FIT = ('mu', 'F0', 'coil_time_constant', 'force_gradient')
JOBS = 2
GOAL_S = 60.0


def cpu_time() -> float:
    """CPU seconds of this process and its finished children."""
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


def run(points, fit, truth: ModelParams) -> dict:
    load_before = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), cpu_time()
    result = identify(points, fit, ModelParams(), jobs=JOBS)
    wall, cpu = time.perf_counter() - wall, cpu_time() - cpu
    load_after = os.getloadavg()[0]
    parameters = {}
    for name in result.fitted:
        low, high = result.ci95[name]
        true = getattr(truth, name)
        parameters[name] = {'value': result.values[name], 'truth': true, 'ci95': [low, high],
                            'truth_in_ci95': bool(low <= true <= high),
                            'relative_error': (result.values[name] - true) / true if true else None}
    return {'fit': list(fit) if not isinstance(fit, str) else fit, 'fitted': list(result.fitted), 'wall_s': wall,
            'cpu_s': cpu, 'load_average_1min_before_after': [load_before, load_after],
            'evaluations': result.evaluations, 'max_evaluations': result.max_evaluations,
            'design_points': result.design_points, 'local_fits': len(result.local_fits),
            'verdict': result.verdict, 'chi2_reduced': result.chi2_reduced, 'parameters': parameters}


def main() -> int:
    points = read_points_csv(DATA / f'{SWEEP}.csv')
    truth = ModelParams(**json.loads((DATA / 'truths.json').read_text())['truths'][SWEEP]['model'])
    predict(truth, points)  # load the compiled kernels before timing
    wall = time.perf_counter()
    predict(ModelParams(), points)
    one_evaluation_s = time.perf_counter() - wall
    given = run(points, FIT, truth)
    auto = run(points, 'auto', truth)
    rows = [[label, record['wall_s'], record['cpu_s'], record['evaluations'], record['design_points'],
             record['verdict'], record['chi2_reduced'], ', '.join(record['fitted'])]
            for label, record in (('--fit ' + ','.join(FIT), given), ('--fit auto', auto))]
    print(format_table(['fit', 'wall s', 'CPU s', 'evaluations', 'design', 'verdict', 'chi2/dof', 'fitted'], rows))
    meets = given['wall_s'] <= GOAL_S
    print(f'one evaluation of the {len(points)} points from rest: {one_evaluation_s:.3f} s; goal <= {GOAL_S:g} s '
          f'with the global stage: {"yes" if meets else "NO"}')
    path = write_results('identify', {
        'data': f'src/capsubot_calibration/test/data/lab_sweeps/{SWEEP}.csv', 'points': len(points),
        'truth': truth.as_dict(), 'start': 'Table 1', 'jobs': JOBS, 'goal_s': GOAL_S, 'meets_goal': meets,
        'one_evaluation_from_rest_s': one_evaluation_s, 'given': given, 'auto': auto,
    })
    print(f'wrote {path}')
    return 0 if meets else 1


if __name__ == '__main__':
    sys.exit(main())
