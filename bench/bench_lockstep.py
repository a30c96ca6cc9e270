"""Benchmark of lockstep simulated time (issue 21): the same result on an idle and on a busy
machine, and how much faster than real time it runs.

One run is the whole suite with a recorder and the closed-loop controller driven through a
60 s profile of simulated time (four stretches, both directions, two speeds) by `capsubot
drive`, and the recorded bag analysed per stretch (capsubot_bag.analysis, as `capsubot demo`
does). Cases, all in one run of this script:
  lockstep_idle     `capsubot up --sim-time --real-time-factor max --lockstep-wait-for
                    capsubot_drive` on the machine as it is
  lockstep_loaded   the same beside BUSY busy-loop processes (default 2)
  real_time         the baseline: `capsubot up` on the wall clock, the same profile in wall
                    seconds (skipped with --no-real-time)
Figures: the wall time of each run (from the profile's start to its end), the speed-up of
lockstep over real time (simulated seconds per wall second), the largest difference of the
per-stretch velocities between idle and loaded (goal: within 1e-6 m/s) and of the housing
position over the whole run (the same sample stamps), the CPU seconds of each node per
simulated second, the recorder's drops, the load average before each run. Goals: the same velocities within
1e-6 m/s, and lockstep at least 5x real time on an idle 2-core machine.

Run from the repository root with the workspace sourced (~3 min; the real-time case 1 min
of it): python bench/bench_lockstep.py; JSON to bench/results/lockstep.json.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import random
import signal
import subprocess
import tempfile
import time

from _common import format_table, write_results

PROFILE = '+0.012:15,-0.012:15,+0.006:15,-0.018:15,0:2'  # 62 s: both ways, three speeds, a stop
PROFILE_S = 62.0
SETTLE_S = 5.0  # s excluded at the start of each stretch (the closed loop settling)
GOAL_SPEEDUP = 5.0
GOAL_SAME_M_S = 1e-6
NODES = ('recorder', 'controller_node', 'sim_node', 'driver_node')


def _cpu_seconds(pid: int) -> float:
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _node_pids(up_pid: int) -> dict[str, int]:
    """The suite's node processes under `capsubot up` (each behind its parent-death wrapper)."""
    pids = {}
    for path in pathlib.Path('/proc').glob('[0-9]*/cmdline'):
        try:
            command = path.read_bytes().decode(errors='replace').split('\0')
        except OSError:
            continue
        name = next((node for node in NODES if any(part.endswith('/' + node) for part in command)), None)
        if name and _is_descendant(int(path.parent.name), up_pid):
            pids[name] = int(path.parent.name)
    return pids


def _is_descendant(pid: int, ancestor: int) -> bool:
    while pid > 1:
        if pid == ancestor:
            return True
        try:
            pid = int(pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError):
            return False
    return False


def run_suite(folder: pathlib.Path, lockstep: bool) -> dict:
    """One run: the suite up, the profile driven, the suite stopped, the bag analysed."""
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': str(random.randint(100, 230))}
    bag = folder / 'bag'
    up_command = ['capsubot', 'up', '--closed-loop', '--record', str(bag)]
    drive_command = ['capsubot', 'drive', '--profile', PROFILE, '--rate', '20',
                     '--wait-for', 'controller_node', '--wait-for', 'recorder']
    if lockstep:
        up_command += ['--sim-time', '--real-time-factor', 'max', '--lockstep-wait-for', 'capsubot_drive']
        drive_command.insert(2, '--sim-time')
    load = os.getloadavg()[0]
    with open(folder / 'up.log', 'w') as log:
        up = subprocess.Popen(up_command, env=env, stdout=log, stderr=subprocess.STDOUT,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while 'suite ready' not in (folder / 'up.log').read_text():
            if up.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'capsubot up did not come up: {(folder / "up.log").read_text()[-2000:]}')
            time.sleep(0.2)
        pids = _node_pids(up.pid)
        cpu_before = {name: _cpu_seconds(pid) for name, pid in pids.items()}
        start = time.perf_counter()
        drive = subprocess.run(drive_command, env=env, capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - start
        cpu = {name: _cpu_seconds(pid) - cpu_before[name] for name, pid in pids.items()}
        if drive.returncode != 0:
            raise RuntimeError(f'capsubot drive exited {drive.returncode}: {drive.stdout[-2000:]}')
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=120)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    from capsubot_bag.analysis import command_tracking_report
    from capsubot_bag.analysis.health import recorder_drops
    from capsubot_bag.analysis.loading import decoded_messages, stamp_seconds
    report = command_tracking_report(bag, folder / 'analysis', settle=SETTLE_S, plots=False)
    stretches = [{'commanded_m_s': row['commanded_m_s'], 'measured_m_s': row['velocity_m_s'],
                  'start_s': row['start_s'], 'end_s': row['end_s']}
                 for row in report.rows if row['commanded_m_s'] not in (None, 0.0)]
    housing = {round(stamp_seconds(m.header.stamp), 9): m.housing
               for _, _, m in decoded_messages(bag, ['/capsubot/tracking'])}
    return {'wall_s': wall, 'load_average_1min_before': load, 'stretches': stretches,
            'cpu_s_per_simulated_s': {name: value / PROFILE_S for name, value in cpu.items()},
            'recorder_dropped': (recorder_drops(bag) or {}).get('totals', {}).get('dropped'),
            '_housing': housing}


def busy_loops(count: int) -> list[subprocess.Popen]:
    return [subprocess.Popen(['bash', '-c', 'while :; do :; done']) for _ in range(count)]


def compare(idle: dict, loaded: dict) -> dict:
    """Largest differences between two lockstep runs: per stretch, and of the housing position
    at the stamps both have (relative to each run's first stretch start)."""
    pairs = list(zip(idle['stretches'], loaded['stretches'], strict=False))
    velocity = float(max(abs(a['measured_m_s'] - b['measured_m_s']) for a, b in pairs))
    starts = float(max(abs(a['start_s'] - b['start_s']) for a, b in pairs))
    common = sorted(set(idle['_housing']) & set(loaded['_housing']))
    position = float(max(abs(idle['_housing'][t] - loaded['_housing'][t]) for t in common))
    return {'stretches': len(pairs), 'same_count': len(idle['stretches']) == len(loaded['stretches']),
            'max_velocity_difference_m_s': velocity, 'max_stretch_start_difference_s': starts,
            'compared_positions': len(common), 'max_position_difference_m': position}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--busy', type=int, default=2, help='busy loops beside the loaded run (default 2)')
    parser.add_argument('--no-real-time', action='store_true', help='skip the 60 s real-time baseline')
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as scratch:
        root = pathlib.Path(scratch)
        for case in ('lockstep_idle', 'lockstep_loaded', 'real_time'):
            if case == 'real_time' and args.no_real_time:
                continue
            folder = root / case
            folder.mkdir()
            loops = busy_loops(args.busy) if case == 'lockstep_loaded' else []
            try:
                results[case] = run_suite(folder, lockstep=case != 'real_time')
            finally:
                for loop in loops:
                    loop.kill()
                    loop.wait()
            print(f'{case}: {results[case]["wall_s"]:.1f} s wall for {PROFILE_S:g} s of the profile')
    same = compare(results['lockstep_idle'], results['lockstep_loaded'])
    for result in results.values():
        result.pop('_housing')
    speedup = PROFILE_S / results['lockstep_idle']['wall_s']
    data = {
        'profile': PROFILE, 'profile_s': PROFILE_S, 'settle_s': SETTLE_S, 'busy_loops': args.busy,
        'cases': results, 'idle_vs_loaded': same,
        'speedup_over_real_time': speedup,
        'real_time_wall_s': results.get('real_time', {}).get('wall_s'),
        'goals': {'same_within_m_s': GOAL_SAME_M_S, 'speedup': GOAL_SPEEDUP},
        'met': {'same': bool(same['same_count'] and same['max_velocity_difference_m_s'] <= GOAL_SAME_M_S),
                'speedup': bool(speedup >= GOAL_SPEEDUP)},
    }
    path = write_results('lockstep', data)
    rows = [[case, result['wall_s'], PROFILE_S / result['wall_s'], result['load_average_1min_before']]
            for case, result in results.items()]
    print(format_table(['case', 'wall s', 'sim s per wall s', 'load before'], rows))
    print(f'idle vs loaded: {same["stretches"]} stretches, largest velocity difference '
          f'{same["max_velocity_difference_m_s"]:.3g} m/s, largest position difference '
          f'{same["max_position_difference_m"]:.3g} m over {same["compared_positions"]} samples')
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
