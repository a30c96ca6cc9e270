"""Benchmark: from `capsubot up` to "suite ready", with warm and with cold caches (issue 10).

Three cases, each with caches of its own (CAPSUBOT_CACHE_DIR, NUMBA_CACHE_DIR,
XDG_CACHE_HOME in a temporary folder):
- cold, prepared: empty caches, then `capsubot prepare` (what `make setup`
  does on a new machine), then `capsubot up`: the first start a user sees;
- warm: `capsubot up` again with those caches (every later start);
- baseline, unprepared: empty caches straight into `capsubot up`, so the nodes
  compile the kernels and build the map while the suite comes up (the first
  start before `capsubot prepare` existed).
Each `capsubot up` runs the sim backend in simulated time at 2x (as `make
demo`) with a recorder, and is stopped with SIGINT once ready. The warm case
is repeated and the median reported.

Run: source env.sh && python bench/bench_cold_start.py
Writes bench/results/cold_start.json and prints a table.
"""
from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from _common import format_table, write_results

WARM_REPEATS = 3
READY_LINE = 'suite ready'
GIVE_UP_S = 600.0


def cache_env(folder: str) -> dict[str, str]:
    return {**os.environ, 'CAPSUBOT_CACHE_DIR': f'{folder}/capsubot',
            'NUMBA_CACHE_DIR': f'{folder}/numba', 'XDG_CACHE_HOME': f'{folder}/xdg',
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def time_prepare(env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(['capsubot', 'prepare'], env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def time_up(env: dict[str, str], bag: str) -> float:
    """Seconds from starting `capsubot up` to its "suite ready" line; then stops it."""
    start = time.perf_counter()
    up = subprocess.Popen(['capsubot', 'up', '--sim-time', '--real-time-factor', '2',
                           '--record', bag], env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, start_new_session=True)
    ready = None
    try:
        for line in up.stdout:
            if READY_LINE in line:
                ready = time.perf_counter() - start
                break
            if time.perf_counter() - start > GIVE_UP_S:
                break
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=120)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    if ready is None:
        raise RuntimeError(f'capsubot up exited {up.returncode} without becoming ready')
    return ready


def main() -> int:
    with tempfile.TemporaryDirectory() as prepared, tempfile.TemporaryDirectory() as bare:
        env = cache_env(prepared)
        prepare_s = time_prepare(env)
        cold_s = time_up(env, f'{prepared}/bag_cold')
        warm = [time_up(env, f'{prepared}/bag_warm{k}') for k in range(WARM_REPEATS)]
        unprepared_s = time_up(cache_env(bare), f'{bare}/bag')
    warm_s = statistics.median(warm)
    rows = [['cold: capsubot prepare (make setup)', prepare_s],
            ['cold: first capsubot up after it', cold_s],
            [f'warm: capsubot up (median of {WARM_REPEATS})', warm_s],
            ['baseline: capsubot up on empty caches, no prepare', unprepared_s]]
    print(format_table(['case', 'seconds'], rows))
    print(f'load average {os.getloadavg()[0]:.2f}; the first ready suite after set-up is '
          f'{unprepared_s / cold_s:.1f}x faster than without capsubot prepare')
    path = write_results('cold_start', {
        'prepare_s': prepare_s, 'cold_up_ready_s': cold_s, 'warm_up_ready_s': warm_s,
        'warm_up_ready_runs_s': warm, 'unprepared_up_ready_s': unprepared_s,
        'up_command': 'capsubot up --sim-time --real-time-factor 2 --record BAG',
    })
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
