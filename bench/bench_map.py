"""Benchmark: building the full default velocity map (issue 5), jobs = 1 vs jobs = 2, and the map of an
electromechanical model (issue 12) against solve_ivp.

The default grid: periods 20..200 ms on the 1 ms step, every whole number of
on-steps (19,729 points), 12 V. The map build is
capsubot_controller.velocity_map.build (steady_state_grid plus the per-point
energy per metre and the file's arrays).

* Table 1 (exact model): jobs = 1 is the baseline of the same run; the goal
  is < 10 s on this 2-core machine.
* An identified-like model with coil lag and a force gradient (the
  integrator), jobs = 2: goal <= 60 s. The baseline of the same run: scipy
  solve_ivp with events (capsubot_sim.model.reference, period iteration from
  rest, rtol 1e-9) timed on SAMPLE grid points and extrapolated to the grid;
  the map's V at those points is compared with it. The map holds the
  model's evaluation (issue 18): where no periodic steady state converges,
  the long-run average over whole periods; its cost is measured against
  the same grid's steady states without that fallback (the map of before),
  in the same run, in CPU seconds (the wall clock of a shared machine
  varies more than the cost).
* The same model with end stops (4 mm behind, 6 mm ahead of the core at
  rest, restitution 0.5), jobs = 2: goal <= 60 s with no unknown point
  where the long-run average exists.

Also times writing and reading the map file and one choice
(VelocityChooser.choose) on the loaded map. Wall and CPU seconds are both
reported (other jobs on the 2 cores stretch the wall clock).

Run: source env.sh && python bench/bench_map.py
Writes bench/results/map.json and prints a table.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

from _common import format_table, time_call, write_results
from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import VelocityChooser
from capsubot_sim.model import ModelParams, steady_state_grid
from capsubot_sim.model.reference import reference_steady_state

GOAL_S = 10.0
GOAL_EXTENDED_S = 60.0
JOBS = (1, 2)
CHOICES = 2000
EXTENDED = ModelParams(mu=0.26, F0=1.38, coil_time_constant=0.0025, force_gradient=25.0)
WITH_STOPS = EXTENDED.replace(stop_backward=0.004, stop_forward=0.006, restitution=0.5)
SAMPLE = 4  # grid points timed with solve_ivp


def cpu_time() -> float:
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


def _timed_build(params: ModelParams, grid: vm.MapGrid) -> tuple[float, float, vm.VelocityMap]:
    wall, cpu = time.perf_counter(), cpu_time()
    built = vm.build(params, grid, jobs=2)
    return time.perf_counter() - wall, cpu_time() - cpu, built


def _statuses(built: vm.VelocityMap) -> dict:
    source = built.source
    return {'known': int(built.converged.sum()), 'averaged': source.get('averaged', 0),
            'unknown_force_law_reversed': source.get('outside_force_law', 0),
            'unknown_diverged': source.get('diverged', 0),
            'unknown_beyond_excursion_limit': source.get('beyond_excursion_limit', 0)}


def _without_averaging(params: ModelParams, built: vm.VelocityMap) -> dict:
    """The same grid's steady states without the averaged fallback (the map of before), timed."""
    wall, cpu = time.perf_counter(), cpu_time()
    plain = steady_state_grid(params, built.period, built.duty, amplitude=built.amplitude, jobs=2,
                              max_periods=vm.MAP_MAX_PERIODS, retry_from_rest=False)
    wall, cpu = time.perf_counter() - wall, cpu_time() - cpu
    return {'build_s': wall, 'cpu_s': cpu, 'known': int(np.count_nonzero(plain.usable))}


def extended_map(grid: vm.MapGrid) -> dict:
    """The integrator's map (jobs 2) against solve_ivp on SAMPLE points of the same grid."""
    vm.build(EXTENDED, vm.MapGrid(0.05, 0.052, 0.001))  # load the integrator's kernels
    wall, cpu, built = _timed_build(EXTENDED, grid)
    before = _without_averaging(EXTENDED, built)
    rng = np.random.default_rng(5)
    candidates = np.flatnonzero(built.converged & (built.duty > 0.15) & (built.duty < 0.85))
    sample = rng.choice(candidates, SAMPLE, replace=False)
    baseline_s, errors = [], []
    for index in sample:
        start = time.perf_counter()
        reference = reference_steady_state(EXTENDED, float(built.period[index]), float(built.duty[index]))
        baseline_s.append(time.perf_counter() - start)
        errors.append(abs(built.velocity[index] - reference.velocity) / abs(reference.velocity))
    per_point = float(np.mean(baseline_s))
    return {'model': EXTENDED.as_dict(), 'points': len(built), 'converged': int(built.converged.sum()),
            'jobs': 2, 'build_s': wall, 'cpu_s': cpu, 'goal_s': GOAL_EXTENDED_S,
            'meets_goal': wall <= GOAL_EXTENDED_S,
            'baseline': 'solve_ivp DOP853 rtol 1e-9 with events, period iteration from rest',
            'baseline_sample_points': [[float(built.period[i]), float(built.duty[i])] for i in sample],
            'baseline_s_per_point': per_point, 'baseline_estimate_s': per_point * len(built),
            'speedup_over_baseline': per_point * len(built) / wall,
            'max_rel_dv_map_vs_baseline': float(max(errors)),
            'statuses': _statuses(built), 'without_averaging': before,
            'averaging_cost_cpu_s': cpu - before['cpu_s']}


def stops_map(grid: vm.MapGrid) -> dict:
    """The map of the model with end stops (jobs 2), and its cost without the averaged fallback."""
    wall, cpu, built = _timed_build(WITH_STOPS, grid)
    before = _without_averaging(WITH_STOPS, built)
    return {'model': WITH_STOPS.as_dict(), 'points': len(built), 'jobs': 2, 'build_s': wall, 'cpu_s': cpu,
            'goal_s': GOAL_EXTENDED_S, 'meets_goal': wall <= GOAL_EXTENDED_S, 'statuses': _statuses(built),
            'without_averaging': before, 'averaging_cost_cpu_s': cpu - before['cpu_s']}


def main() -> int:
    grid = vm.MapGrid()
    vm.build(grid=vm.MapGrid(0.05, 0.052, 0.001))  # compile the model's kernel before timing
    rows, records = [], []
    built = None
    for jobs in JOBS:
        seconds, built = time_call(lambda jobs=jobs: vm.build(grid=grid, jobs=jobs))
        converged = int(built.converged.sum())
        records.append({'jobs': jobs, 'points': len(built), 'converged': converged,
                        'build_s': seconds, 'points_per_s': len(built) / seconds,
                        'goal_s': GOAL_S, 'meets_goal': seconds < GOAL_S})
        rows.append([jobs, len(built), converged, seconds, len(built) / seconds,
                     'yes' if seconds < GOAL_S else 'no'])
    speedup = records[0]['build_s'] / records[1]['build_s']
    with tempfile.TemporaryDirectory() as folder:
        path = f'{folder}/map.npz'
        save_s, _ = time_call(lambda: built.save(path), repeat=3)
        load_s, loaded = time_call(lambda: vm.load(path), repeat=3)
        size = (built.save(path)).stat().st_size
    chooser = VelocityChooser(loaded)
    speeds = [(-1) ** i * 0.02 * (i % 97) / 97 + 1e-5 for i in range(CHOICES)]
    choose_s, _ = time_call(lambda: [chooser.choose(v) for v in speeds])
    extended = extended_map(grid)
    rows.append(['2 (coil lag, gradient)', extended['points'], extended['converged'], extended['build_s'],
                 extended['points'] / extended['build_s'],
                 f"{'yes' if extended['meets_goal'] else 'no'} (<= {GOAL_EXTENDED_S:g} s)"])
    with_stops = stops_map(grid)
    rows.append(['2 (... and end stops)', with_stops['points'], with_stops['statuses']['known'],
                 with_stops['build_s'], with_stops['points'] / with_stops['build_s'],
                 f"{'yes' if with_stops['meets_goal'] else 'no'} (<= {GOAL_EXTENDED_S:g} s)"])
    print(format_table(['jobs', 'points', 'converged', 'build s', 'points/s', f'< {GOAL_S:g} s'],
                       rows))
    print(f'speed-up jobs 2 / jobs 1: {speedup:.2f}x; file {size / 1e3:.0f} kB, save '
          f'{save_s * 1e3:.0f} ms, load {load_s * 1e3:.0f} ms; choose '
          f'{choose_s / CHOICES * 1e6:.0f} us per command')
    print(f"electromechanical model: {extended['build_s']:.1f} s wall, {extended['cpu_s']:.1f} s CPU; "
          f"solve_ivp with events {extended['baseline_s_per_point']:.2f} s per point, "
          f"{extended['baseline_estimate_s'] / 3600:.1f} h for the grid "
          f"({extended['speedup_over_baseline']:.0f}x); largest |dV|/V at the sampled points "
          f"{extended['max_rel_dv_map_vs_baseline']:.1e}")
    for name, run in (('electromechanical', extended), ('with end stops', with_stops)):
        statuses, before = run['statuses'], run['without_averaging']
        print(f"{name}: {statuses['known']} known ({statuses['averaged']} long-run averages), unknown: "
              f"{statuses['unknown_force_law_reversed']} force law reversed, {statuses['unknown_diverged']} "
              f"diverged; without the averaged fallback {before['known']} known in {before['build_s']:.1f} s, "
              f"{before['cpu_s']:.1f} s CPU (the fallback: {run['averaging_cost_cpu_s']:+.1f} s CPU)")
    path = write_results('map', {
        'grid': {**grid.as_dict(), 'points': grid.size},
        'runs': records,
        'speedup_jobs2_over_jobs1': speedup,
        'file_bytes': size, 'save_s': save_s, 'load_s': load_s,
        'choose_s_per_command': choose_s / CHOICES,
        'electromechanical': extended,
        'with_stops': with_stops,
    })
    print(f'wrote {path}')
    return 0 if extended['meets_goal'] and with_stops['meets_goal'] else 1


if __name__ == '__main__':
    sys.exit(main())
