"""Writes ideal_reference.json: the ideal model (Table 1) as computed by the code before the model family.

The numbers come from the capsubot_sim of REFERENCE_COMMIT (before issue 12
added the electromechanical model family), so test_sim_model_family.py checks
the current code against an implementation that is not itself. From the
repository root, in a shell with the workspace (`source env.sh`):

    python src/capsubot_sim/test/data/make_ideal_reference.py

It extracts src/capsubot_sim/capsubot_sim of that commit (`git archive`; the
clone needs that commit in its history) into a temporary folder, runs it there
in a subprocess with a fresh numba cache, and rewrites ideal_reference.json.
The output is deterministic on one machine: the same bytes on every run (no
dates, paths or machine names; one process, fixed points). On another CPU the
solver-limited numbers (velocities, distances, works) change in their last
digits, within the tests' bounds (README.md beside this file: which numbers
the tests compare, to what tolerance, and why). The committed numbers were
written on another machine (b798002): keep them, as a sample from a CPU other
than the one the tests run on, unless the reference itself must change.
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile

REFERENCE_COMMIT = '67769466fdac7c2e651684afe18b87b6e5432519'
OUTPUT = pathlib.Path(__file__).resolve().parent / 'ideal_reference.json'
PACKAGE_PATH = 'src/capsubot_sim/capsubot_sim'
COMPUTE_FLAG = '--compute-with-the-old-code'  # how main() runs this file again, in the subprocess
DESCRIPTION = (f'Ideal model (Table 1) results computed by capsubot_sim at commit {REFERENCE_COMMIT} '
               '(before issue 12) with make_ideal_reference.py; README.md beside this file says to '
               'which tolerance the tests compare the current code with them.')


def compute() -> dict:
    """The reference numbers, from whichever capsubot_sim is imported (the old one, via PYTHONPATH)."""
    import numpy as np

    from capsubot_sim.model import ModelParams, pwm_grid, steady_state, steady_state_grid
    from capsubot_sim.simulator import ScheduleRequest, Simulator, SupplySettings

    params = ModelParams()
    periods, duties = pwm_grid()
    idx = np.arange(0, periods.size, 97)
    force = params.F0 * 12.0 / 12.0
    grid = steady_state_grid(params, periods[idx], duties[idx], force)
    force10 = params.F0 * 10.0 / 12.0
    idx10 = np.arange(3, periods.size, 991)
    grid10 = steady_state_grid(params, periods[idx10], duties[idx10], force10)
    singles = []
    for period, duty, point_force, mu in [(0.06, 0.3, None, 0.29), (0.1, 0.7, None, 0.29), (0.08, 0.5, 1.0, 0.29),
                                          (0.15, 0.2, None, 0.35), (0.045, 0.45, None, 0.2)]:
        result = steady_state(params.replace(mu=mu), period, duty, point_force)
        singles.append({'period': period, 'duty': duty, 'force': point_force, 'mu': mu,
                        'velocity': result.velocity, 'converged': result.converged,
                        'distance': result.distance, 'solenoid_work': result.solenoid_work})
    sim = Simulator(params, supply=SupplySettings(nominal_voltage=12.0))
    voltages = np.zeros(80)
    voltages[:24] = 12.0
    sim.submit(ScheduleRequest(start_ns=1_000_000, step=0.001, voltages=voltages, sequence=1))
    states = sim.advance(2_000_000_000).states
    pick = np.arange(0, len(states), 37)
    return {
        'description': DESCRIPTION,
        'grid': {'period': periods[idx].tolist(), 'duty': duties[idx].tolist(), 'force': force,
                 'velocity': grid.velocity.tolist(), 'converged': grid.converged.tolist(),
                 'solenoid_work': grid.solenoid_work.tolist(), 'distance': grid.distance.tolist()},
        'grid_10V': {'period': periods[idx10].tolist(), 'duty': duties[idx10].tolist(), 'force': force10,
                     'velocity': grid10.velocity.tolist(), 'converged': grid10.converged.tolist()},
        'singles': singles,
        'simulator': {'schedule_start_ns': 1_000_000, 'step': 0.001, 'on_steps': 24, 'period_steps': 80,
                      'amplitude_v': 12.0, 'advance_to_ns': 2_000_000_000,
                      'time_ns': states.time_ns[pick].tolist(), 'x': states.x[pick].tolist(),
                      'xi': states.xi[pick].tolist(), 'x_dot': states.x_dot[pick].tolist()},
    }


def main() -> None:
    repository = pathlib.Path(subprocess.run(['git', 'rev-parse', '--show-toplevel'], cwd=OUTPUT.parent,
                                             check=True, capture_output=True, text=True).stdout.strip())
    if subprocess.run(['git', 'cat-file', '-e', REFERENCE_COMMIT + '^{commit}'], cwd=repository,
                      capture_output=True).returncode:
        sys.exit(f'make_ideal_reference: commit {REFERENCE_COMMIT} is not in this clone\'s history '
                 '(a shallow clone? run `git fetch --unshallow`)')
    with tempfile.TemporaryDirectory(prefix='capsubot-ideal-reference-') as scratch:
        archive = subprocess.run(['git', 'archive', REFERENCE_COMMIT, PACKAGE_PATH], cwd=repository,
                                 check=True, capture_output=True).stdout
        subprocess.run(['tar', '-x', '-C', scratch], input=archive, check=True)
        old_package = pathlib.Path(scratch) / 'src' / 'capsubot_sim'
        env = dict(os.environ, NUMBA_CACHE_DIR=str(pathlib.Path(scratch) / 'numba'),
                   PYTHONPATH=os.pathsep.join(filter(None, [str(old_package), os.environ.get('PYTHONPATH')])))
        text = subprocess.run([sys.executable, __file__, COMPUTE_FLAG, str(old_package)], env=env, check=True,
                              capture_output=True, text=True).stdout
    OUTPUT.write_text(text)
    print(f'wrote {OUTPUT} from capsubot_sim at {REFERENCE_COMMIT}')


def compute_and_print(old_package: str) -> None:
    import capsubot_sim
    if not pathlib.Path(capsubot_sim.__file__).resolve().is_relative_to(pathlib.Path(old_package).resolve()):
        sys.exit(f'make_ideal_reference: imported {capsubot_sim.__file__}, not the code of {REFERENCE_COMMIT}')
    sys.stdout.write(json.dumps(compute(), indent=1))


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == COMPUTE_FLAG:
        compute_and_print(sys.argv[2])
    else:
        main()
