"""The comparisons of the current code with data/ideal_reference.json, and the bound of each.

data/ideal_reference.json holds steady states solved by the code before the
model family, on another machine, to the same solver tolerance DEFAULT_TOL.
Each solved orbit s (scaled as in model.steady) is within DEFAULT_TOL /
(1 - rho) of the exact orbit (rho: its multiplier, model.steady's docstring),
so two solutions are within twice that of each other, and a per-period figure
Q(s) within sum_i |dQ/ds_i| times that; the sensitivities below bound those
sums at the reference points (test_sim_model_family checks that they do).
Beyond the tolerance the solver's last digits depend on the CPU (libm and
LAPACK kernels are chosen at run time): no comparison with stored numbers may
be tighter. data/README.md lists the comparisons, bounds and measured margins.

Run as a script, it prints each comparison's largest deviation, deviation /
bound (the tests require <= 1) and bound relative to the compared value (how
small a change the test still catches):

    python src/capsubot_sim/test/reference_comparisons.py
"""
import dataclasses
import json
import pathlib

import numpy as np

from capsubot_sim.model import ModelParams, _kernel, steady_state, steady_state_grid
from capsubot_sim.model.steady import DEFAULT_TOL
from capsubot_sim.simulator import ScheduleRequest, Simulator

REFERENCE = json.loads((pathlib.Path(__file__).parent / 'data' / 'ideal_reference.json').read_text())
IDEAL = ModelParams()
VELOCITY_SENSITIVITY = 1.5  # sum_i |dV/ds_i| / (F omega / c); at most 1.27 at the reference points
WORK_SENSITIVITY = 4.0  # sum_i |dW/ds_i| / (F^2 / c), W the solenoid work per period; at most 3.64
# The simulator's samples involve no solver: exact motion, events to machine precision. Rounding of
# about 1e-15 of the scales per period, amplified by at most 1 / (1 - rho) = 5.5 on this schedule's
# orbit, is what may differ between machines: 1e-12 of the scales leaves a factor of 100 over that.
SIMULATOR_ROUNDING = 1e-12


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Values computed now against the stored ones; each |now - stored| must be <= bound (SI units)."""

    name: str
    now: np.ndarray
    stored: np.ndarray
    bound: np.ndarray

    def worst(self) -> float:
        """max |now - stored| / bound (<= 1 passes)."""
        return float(np.max(np.abs(self.now - self.stored) / self.bound))


def _comparison(name, now, stored, bound) -> Comparison:
    now, stored = (np.atleast_1d(np.asarray(value, dtype=float)) for value in (now, stored))
    return Comparison(name, now, stored, np.broadcast_to(np.asarray(bound, dtype=float), now.shape))


def scales(params: ModelParams, force: float) -> np.ndarray:
    """(x_dot m/s, xi m, xi_dot m/s) per unit of the scaled orbit for force amplitude F (N), as model.steady."""
    velocity = force * params.omega / params.c
    return np.array([velocity, force / params.c, velocity])


def solved_bound(multiplier, scale: float, sensitivity: float) -> np.ndarray:
    """Largest |Q - Q_stored| of a per-period figure Q (in units of scale) of two solutions to DEFAULT_TOL."""
    return 2.0 * sensitivity * DEFAULT_TOL * scale / (1.0 - np.asarray(multiplier))


def stuck_work_bound(params: ModelParams, force: float, orbit) -> np.ndarray:
    """Largest |solenoid work| (J) per period of a solved orbit (n x 3, SI) on which the housing never moves.

    With the housing at rest the solenoid's work is the change of the core's
    energy E = c xi^2 / 2 + m xi_dot^2 / 2 over the period (zero on the exact
    orbit), and the solved orbit changes by at most DEFAULT_TOL (scaled) in a
    period: |W| <= DEFAULT_TOL (c |xi| xi_scale + m |xi_dot| v_scale), where
    m v_scale^2 = (F^2 / c) (M + m) / M.
    """
    scaled = np.abs(np.asarray(orbit)) / scales(params, force)
    return DEFAULT_TOL * force ** 2 / params.c * (scaled[..., 1] + (params.M + params.m) / params.M * scaled[..., 2])


def grid_comparisons(key: str, amplitude: float):
    """(grid result now, stored moving mask, comparisons) for REFERENCE[key] solved at amplitude (V)."""
    stored = REFERENCE[key]
    force = IDEAL.force_at_voltage(amplitude)
    result = steady_state_grid(IDEAL, np.array(stored['period']), np.array(stored['duty']), amplitude=amplitude)
    moving = np.abs(stored['velocity']) > 0.0
    velocity_bound = solved_bound(result.multiplier, scales(IDEAL, force)[0], VELOCITY_SENSITIVITY)
    comparisons = [_comparison(f'{key}.velocity', result.velocity[moving], np.array(stored['velocity'])[moving],
                               velocity_bound[moving])]
    if 'solenoid_work' in stored:
        work_bound = solved_bound(result.multiplier, force ** 2 / IDEAL.c, WORK_SENSITIVITY)
        comparisons += [
            _comparison(f'{key}.solenoid_work', result.solenoid_work[moving],
                        np.array(stored['solenoid_work'])[moving], work_bound[moving]),
            _comparison(f'{key}.solenoid_work, stuck', result.solenoid_work[~moving], 0.0,
                        stuck_work_bound(IDEAL, force, result.orbit[~moving])),
        ]
    return result, moving, comparisons


def single_comparisons():
    """[(point, steady state now, comparisons)] for the stored single points."""
    out = []
    for i, point in enumerate(REFERENCE['singles']):
        params = IDEAL.replace(mu=point['mu'])
        result = steady_state(params, point['period'], point['duty'], point['force'])
        bound = solved_bound(result.multiplier, scales(params, point['force'] or params.F0)[0], VELOCITY_SENSITIVITY)
        out.append((point, result, [
            _comparison(f'singles[{i}].velocity', result.velocity, point['velocity'], bound),
            _comparison(f'singles[{i}].distance', result.distance, point['distance'], bound * point['period']),
        ]))
    return out


def simulator_comparisons():
    """(sample times now, ns; comparisons) of the stored simulator run."""
    run = REFERENCE['simulator']
    sim = Simulator(IDEAL)
    voltages = [run['amplitude_v']] * run['on_steps'] + [0.0] * (run['period_steps'] - run['on_steps'])
    sim.submit(ScheduleRequest(start_ns=run['schedule_start_ns'], step=run['step'], voltages=voltages, sequence=1))
    states = sim.advance(run['advance_to_ns']).states
    picked = np.searchsorted(states.time_ns, run['time_ns'])
    velocity_scale, xi_scale, _ = scales(IDEAL, IDEAL.F0)
    travel = np.max(np.abs(run['x']))
    return states.time_ns[picked], [
        _comparison(f'simulator.{name}', getattr(states, name)[picked], run[name], SIMULATOR_ROUNDING * scale)
        for name, scale in (('x', travel), ('xi', xi_scale), ('x_dot', velocity_scale))]


def sensitivities(params: ModelParams, period: float, duty: float, force: float, orbit) -> tuple[float, float]:
    """(sum_i |dV/ds_i| / v_scale, sum_i |dW/ds_i| / (F^2 / c)) of one period from the orbit (central differences)."""
    orbit_scales = scales(params, force)
    forces, durations = np.array([force, 0.0]), np.array([duty * period, (1.0 - duty) * period])
    s, image, acc = np.asarray(orbit) / orbit_scales, np.empty(3), np.empty(_kernel.N_ACC)
    step = 1e-6
    gradient = np.empty((2, 3))
    for i in range(3):
        sides = []
        for sign in (1.0, -1.0):
            shifted = s.copy()
            shifted[i] += sign * step
            _kernel.period_map(params.kernel_constants, forces, durations, orbit_scales, shifted, image, acc,
                               np.empty(0), np.empty((_kernel.N_OUT, 0)))
            sides.append((acc[_kernel.ACC_DISTANCE] / period, acc[_kernel.ACC_SOLENOID_WORK]))
        gradient[:, i] = (np.array(sides[0]) - np.array(sides[1])) / (2.0 * step)
    return np.abs(gradient[0]).sum() / orbit_scales[0], np.abs(gradient[1]).sum() / (force ** 2 / params.c)


def main() -> None:
    comparisons = grid_comparisons('grid', 12.0)[2] + grid_comparisons('grid_10V', 10.0)[2]
    comparisons += [c for _, _, point in single_comparisons() for c in point] + simulator_comparisons()[1]
    print(f'{"comparison (SI units)":32s} {"max |dev|":>10s} {"dev/bound":>10s} {"min b/|Q|":>10s} {"med b/|Q|":>10s}')
    for c in comparisons:
        nonzero = c.stored != 0.0
        relative = c.bound[nonzero] / np.abs(c.stored[nonzero]) if nonzero.any() else np.array([np.nan])
        print(f'{c.name:32s} {np.max(np.abs(c.now - c.stored)):10.3e} {c.worst():10.3e} '
              f'{np.min(relative):10.3e} {np.median(relative):10.3e}')


if __name__ == '__main__':
    main()
