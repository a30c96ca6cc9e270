"""Synthetic lab sweeps for the identification's acceptance tests, from integrators that are not the
project's engines (test helper).

A truth is a model; its measured velocity at a PWM point is what a lab's
x_t / t would give: the motion integrated from rest by a fixed-step RK4
integrator with event bisection, in blocks of BLOCK_PERIODS whole periods,
until two successive blocks agree to STEADY_RTOL (a steady state: the last
block's average), or else (no steady state) the average over the blocks
after the first half of MAX_BLOCKS, with their standard error added to the
uncertainty. A point whose core swings beyond EXCURSION_LIMIT on a side
without a stop is left out, as no lab measures a robot that breaks.

Two integrators: fixed_step.py (src/capsubot_sim/test, the whole model family:
coil, gradient, gap law, back-EMF, stops) and, here, one for a truth outside
the family: the paper's model with coil lag whose housing meets Coulomb
friction plus quadratic drag, F = -N sgn(x_dot) - drag x_dot |x_dot|.
Nothing is shared with capsubot_sim.model._kernel but the physics.

`python lab_sweeps.py` (from src/capsubot_calibration/test, with env.sh and
src/capsubot_sim/test on PYTHONPATH) rewrites data/lab_sweeps/*.csv (a
points table with the columns role: fit or held_out, exact_velocity_mps
and steady besides) and truths.json; test_calibration_acceptance.py
checks a few rows against a fresh integration.
"""
from __future__ import annotations

import csv
import json
import math
import pathlib

import numpy as np
from numba import njit

import fixed_step
from capsubot_calibration.points import CSV_COLUMNS, CSV_UNCERTAINTY, MeasuredPoints, read_points_csv
from capsubot_sim.model import ModelParams

DATA = pathlib.Path(__file__).resolve().parent / 'data' / 'lab_sweeps'
STEP = 5e-5  # s: RK4 step
BLOCK_PERIODS = 25
MAX_BLOCKS = 40
STEADY_RTOL = 1e-7
EXCURSION_LIMIT = 0.1  # m
NOISE = 0.01  # relative, with a floor of a tenth of the largest |V|

# The family's truths across its bounds: negative and positive gradients, coil 0 to 10 ms, with and
# without stops, the gap law with back-EMF; and one outside it (quadratic drag, 'drag' kg/m).
TRUTHS = {
    'ideal': {'mu': 0.35, 'F0': 1.1},
    'lag_negative_gradient': {'coil_time_constant': 0.004, 'force_gradient': -40.0},
    'lag_positive_gradient': {'mu': 0.26, 'F0': 1.38, 'coil_time_constant': 0.0025, 'force_gradient': 25.0},
    'stops': {'mu': 0.25, 'F0': 1.4, 'coil_time_constant': 0.006, 'force_gradient': 15.0,
              'stop_backward': 0.004, 'stop_forward': 0.003, 'restitution': 0.5},
    'gap_law': {'mu': 0.2, 'F0': 0.7, 'coil_time_constant': 0.01, 'air_gap': 0.012, 'stop_forward': 0.006,
                'stop_backward': 0.008, 'restitution': 0.3, 'inductance_gap_share': 0.4},
}
OUTSIDE = {'quadratic_drag': ({'mu': 0.2, 'F0': 1.3, 'coil_time_constant': 0.002}, 30.0)}


def design(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(periods s, duties) of a lab's sweeps: duty sweeps at 60 and 100 ms, period sweeps at tau 0.3 and
    0.7 (40 to 120 ms), 12 points spread over the rest, and 12 more to hold out (the last 12)."""
    period = [0.06] * 9 + [0.1] * 9 + list(np.linspace(0.04, 0.12, 9)) * 2
    duty = list(np.linspace(0.1, 0.9, 9)) * 2 + [0.3] * 9 + [0.7] * 9
    period += list(rng.uniform(0.04, 0.12, 24))
    duty += list(rng.uniform(0.15, 0.85, 24))
    return np.round(period, 6), np.round(duty, 6)


@njit(cache=True)
def _drag_rhs(p, mode, u, y):
    """y = (x, x_dot, xi, xi_dot, i); p = (M, m, c, N, F0, tau, drag); mode: sign of x_dot, 0 stuck."""
    d = np.zeros(5)
    if p[5] > 0.0:
        d[4] = (u - y[4]) / p[5]
    current = y[4] if p[5] > 0.0 else u
    fe = p[4] * current
    core = (fe - p[2] * y[2]) / p[1]
    d[2] = y[3]
    if mode == 0:
        d[3] = core
        return d
    housing = (p[2] * y[2] - fe - mode * p[3] - p[6] * y[1] * abs(y[1])) / p[0]
    d[0] = y[1]
    d[1] = housing
    d[3] = core - housing
    return d


@njit(cache=True)
def _drag_step(p, mode, u, y, h):
    k1 = _drag_rhs(p, mode, u, y)
    k2 = _drag_rhs(p, mode, u, y + 0.5 * h * k1)
    k3 = _drag_rhs(p, mode, u, y + 0.5 * h * k2)
    k4 = _drag_rhs(p, mode, u, y + h * k3)
    return y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def _drag_mode(p, u, y):
    if y[1] != 0.0:
        return 1 if y[1] > 0.0 else -1
    f = p[2] * y[2] - p[4] * (y[4] if p[5] > 0.0 else u)
    if abs(f) <= p[3]:
        return 0
    return 1 if f > 0.0 else -1


@njit(cache=True)
def _drag_switched(p, mode, u, y):
    if mode != 0:
        return mode * y[1] <= 0.0
    return abs(p[2] * y[2] - p[4] * (y[4] if p[5] > 0.0 else u)) > p[3]


@njit(cache=True)
def drag_periods(p, drive, on, off, y0, periods, step):
    """Integrate `periods` PWM periods (drive u for `on` s, 0 for `off` s) from y0; per-period distances."""
    y = y0.copy()
    distances = np.empty(periods)
    for q in range(periods):
        start = y[0]
        for piece in range(2):
            u = drive if piece == 0 else 0.0
            duration = on if piece == 0 else off
            n_steps = max(1, int(math.ceil(duration / step)))
            h = duration / n_steps
            mode = _drag_mode(p, u, y)
            for _ in range(n_steps):
                remaining = h
                for _ in range(1000):
                    trial = _drag_step(p, mode, u, y, remaining)
                    if not _drag_switched(p, mode, u, trial):
                        y = trial
                        break
                    lo = 0.0
                    hi = remaining
                    for _ in range(60):
                        mid = 0.5 * (lo + hi)
                        if _drag_switched(p, mode, u, _drag_step(p, mode, u, y, mid)):
                            hi = mid
                        else:
                            lo = mid
                    y = _drag_step(p, mode, u, y, hi)
                    if mode != 0:
                        y[1] = 0.0
                    mode = _drag_mode(p, u, y)
                    remaining -= hi
                    if remaining <= 0.0:
                        break
        distances[q] = y[0] - start
    return y, distances


def _periods(name: str, params: ModelParams, period: float, duty: float, y: np.ndarray | None,
             count: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(final state, per-period distances, smallest and largest xi seen) of `count` periods from y
    (rest: None); for the drag truth the extremes at the period boundaries."""
    if name in OUTSIDE:
        drag = OUTSIDE[name][1]
        p = np.array([params.M, params.m, params.c, params.N, params.F0, params.coil_time_constant, drag])
        state = np.zeros(5) if y is None else y
        final, distances = drag_periods(p, 1.0, duty * period, (1.0 - duty) * period, state, count, STEP)
        return final, distances, final[2], final[2]
    figures = fixed_step.new_figures()
    p = fixed_step.pack(params)
    state = np.zeros(5) if y is None else y
    distances = np.empty(count)
    for q in range(count):
        before = figures[fixed_step.F_DISTANCE]
        state = fixed_step.run(p, np.array([1.0, 0.0]), np.array([duty * period, (1.0 - duty) * period]), state,
                               STEP, figures)
        distances[q] = figures[fixed_step.F_DISTANCE] - before
    return state, distances, figures[fixed_step.F_XI_MIN], figures[fixed_step.F_XI_MAX]


def long_run_velocity(name: str, params: ModelParams, period: float, duty: float) -> tuple[float, float, bool]:
    """(V m/s, its standard error m/s: 0 when steady, steady) of a lab's x_t / t; NaN where the core swings
    beyond EXCURSION_LIMIT on a side without a stop or the truth's linear force law reverses
    (1 + force_gradient xi <= 0: no model of the family there)."""
    y = None
    averages: list[float] = []
    for _ in range(MAX_BLOCKS):
        y, distances, low, high = _periods(name, params, period, duty, y, BLOCK_PERIODS)
        beyond = ((params.stop_forward == 0.0 and high > EXCURSION_LIMIT)
                  or (params.stop_backward == 0.0 and -low > EXCURSION_LIMIT))
        reversed_force = min(1.0 + params.force_gradient * low, 1.0 + params.force_gradient * high) <= 0.0
        if beyond or reversed_force or not np.all(np.isfinite(y)):
            return math.nan, math.nan, False
        averages.append(float(distances.sum() / (BLOCK_PERIODS * period)))
        if len(averages) >= 3:
            last, before = averages[-1], averages[-2]
            if abs(last - before) <= STEADY_RTOL * max(abs(last), 1e-6):
                return last, 0.0, True
    kept = np.array(averages[MAX_BLOCKS // 2:])
    return float(kept.mean()), float(kept.std(ddof=1) / math.sqrt(kept.size)), False


def truth_params(name: str) -> ModelParams:
    values = TRUTHS[name] if name in TRUTHS else OUTSIDE[name][0]
    return ModelParams(**values)


def generate(name: str, seed: int) -> dict:
    """Write data/lab_sweeps/<name>.csv (fitting points, then the 12 held out) and return its record."""
    rng = np.random.default_rng(seed)
    params = truth_params(name)
    period, duty = design(rng)
    exact, standard_error, steady = [], [], []
    for t, d in zip(period, duty, strict=True):
        v, error, settled = long_run_velocity(name, params, float(t), float(d))
        exact.append(v)
        standard_error.append(error)
        steady.append(settled)
    exact_array = np.array(exact)
    kept = np.isfinite(exact_array)
    scale = np.nanmax(np.abs(exact_array))
    sigma = np.hypot(NOISE * np.maximum(np.abs(exact_array), 0.1 * scale), np.nan_to_num(standard_error))
    measured = exact_array + sigma * rng.standard_normal(exact_array.size)
    held_out = np.arange(period.size) >= period.size - 12
    DATA.mkdir(parents=True, exist_ok=True)
    with (DATA / f'{name}.csv').open('w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS + (CSV_UNCERTAINTY, 'role', 'exact_velocity_mps', 'steady'))
        for i in np.flatnonzero(kept):
            writer.writerow([repr(float(period[i])), repr(float(duty[i])), '12.0', repr(float(measured[i])),
                             repr(float(sigma[i])), 'held_out' if held_out[i] else 'fit',
                             repr(float(exact_array[i])), 'yes' if steady[i] else 'no'])
    return {'model': params.as_dict(), 'drag_kg_per_m': OUTSIDE[name][1] if name in OUTSIDE else 0.0,
            'seed': seed, 'points': int(kept.sum()), 'left_out': int((~kept).sum()),
            'unsteady': int(np.count_nonzero(~np.array(steady)[kept]))}


def read_sweep(name: str) -> tuple[MeasuredPoints, MeasuredPoints, np.ndarray, ModelParams]:
    """(points to fit, points held out, the exact V of those held out m/s, the truth) of a sweep file."""
    points = read_points_csv(DATA / f'{name}.csv')
    with (DATA / f'{name}.csv').open(newline='', encoding='utf-8') as handle:
        rows = list(csv.DictReader(handle))
    held_out = np.array([row['role'] == 'held_out' for row in rows])
    exact = np.array([float(row['exact_velocity_mps']) for row in rows])
    return points.subset(~held_out), points.subset(held_out), exact[held_out], truth_params(name)


def main() -> None:
    record = {'step_s': STEP, 'block_periods': BLOCK_PERIODS, 'max_blocks': MAX_BLOCKS, 'noise': NOISE,
              'excursion_limit_m': EXCURSION_LIMIT, 'truths': {}}
    for seed, name in enumerate(list(TRUTHS) + list(OUTSIDE)):
        record['truths'][name] = generate(name, seed)
        print(name, 'done', flush=True)
    (DATA / 'truths.json').write_text(json.dumps(record, indent=1) + '\n')


if __name__ == '__main__':
    main()
