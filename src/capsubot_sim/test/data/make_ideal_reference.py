"""Velocities of the ideal model computed by the code before issue 12 (the reference fixture).

Run once at commit 67769466 (before the model family existed) from the worktree root:
    python src/capsubot_sim/test/data/make_ideal_reference.py
which wrote ideal_reference.json; tests compare the current code against it.
"""
import json, subprocess
import numpy as np
from capsubot_sim.model import ModelParams, steady_state, steady_state_grid, pwm_grid, CapsuleState, propagate_piecewise
from capsubot_sim.simulator import Simulator, ScheduleRequest, SupplySettings

params = ModelParams()
periods, duties = pwm_grid()
idx = np.arange(0, periods.size, 97)
force = params.F0 * 12.0 / 12.0
grid = steady_state_grid(params, periods[idx], duties[idx], force)
force10 = params.F0 * 10.0 / 12.0
idx10 = np.arange(3, periods.size, 991)
grid10 = steady_state_grid(params, periods[idx10], duties[idx10], force10)
singles = []
for T, d, F, mu in [(0.06, 0.3, None, 0.29), (0.1, 0.7, None, 0.29), (0.08, 0.5, 1.0, 0.29), (0.15, 0.2, None, 0.35), (0.045, 0.45, None, 0.2)]:
    p = params.replace(mu=mu)
    r = steady_state(p, T, d, F)
    singles.append({'period': T, 'duty': d, 'force': F, 'mu': mu, 'velocity': r.velocity, 'converged': r.converged,
                    'distance': r.distance, 'solenoid_work': r.solenoid_work})
sim = Simulator(params, supply=SupplySettings(nominal_voltage=12.0))
v = np.zeros(80); v[:24] = 12.0
sim.submit(ScheduleRequest(start_ns=1_000_000, step=0.001, voltages=v, sequence=1))
res = sim.advance(2_000_000_000)
pick = np.arange(0, len(res.states), 37)
commit = subprocess.run(['git', 'rev-parse', 'HEAD'], capture_output=True, text=True).stdout.strip()
out = {
    'description': 'Ideal model (Table 1) results computed by the code before issue 12 (commit %s); '
                   'tests require the current code to reproduce them to 1e-12 relative.' % commit,
    'grid': {'period': periods[idx].tolist(), 'duty': duties[idx].tolist(), 'force': force,
             'velocity': grid.velocity.tolist(), 'converged': grid.converged.tolist(),
             'solenoid_work': grid.solenoid_work.tolist(), 'distance': grid.distance.tolist()},
    'grid_10V': {'period': periods[idx10].tolist(), 'duty': duties[idx10].tolist(), 'force': force10,
                 'velocity': grid10.velocity.tolist(), 'converged': grid10.converged.tolist()},
    'singles': singles,
    'simulator': {'schedule_start_ns': 1_000_000, 'step': 0.001, 'on_steps': 24, 'period_steps': 80,
                  'amplitude_v': 12.0, 'advance_to_ns': 2_000_000_000,
                  'time_ns': res.states.time_ns[pick].tolist(), 'x': res.states.x[pick].tolist(),
                  'xi': res.states.xi[pick].tolist(), 'x_dot': res.states.x_dot[pick].tolist()},
}
json.dump(out, open('src/capsubot_sim/test/data/ideal_reference.json', 'w'), indent=1)
print(len(idx), len(idx10), grid.converged.sum(), commit)
