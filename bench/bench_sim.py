"""Benchmark of sim_node: achievable real-time factor and real-time jitter of the state topic.

Cases (state at 1 kHz and tracking at 240 Hz of simulated time throughout):
  library                 Simulator.advance in 5 ms chunks, no ROS (the baseline of this run)
  afap_no_subscriber      sim_node as fast as possible, nobody subscribed
  afap_tracking_subscriber  the same with this process taking tracking as Python messages
                          (as a Python controller would)
  afap_raw_subscriber     the same with this process taking state and tracking serialized
                          (as a recorder or a C++ node would)
  For each: wall-clock real-time factor, and the node's CPU-time factor (what it reaches
  with a core to itself; this machine may be shared).
  real_time               sim_node on the wall clock for --real-time-s seconds: intervals
                          between state receive times, receive latency, and the node's own
                          publish lateness (publish time minus sample instant, /diagnostics)
  sleep_overshoot_ms      baseline of the real-time case: how late 1 ms sleeps wake up here
Goals (issue 3): real-time factor >= 20, p99 jitter < 1 ms.

Run from the repository root with the workspace sourced:
  python bench/bench_sim.py            (~40 s; JSON to bench/results/sim.json)
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 200))

import numpy as np  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from _common import format_table, write_results  # noqa: E402
from capsubot_msgs.msg import CapsuleState, Tracking  # noqa: E402
from capsubot_msgs.srv import StepSimulation  # noqa: E402
from capsubot_sim.simulator import ScheduleRequest, Simulator  # noqa: E402
from support.ros.client import TestClient  # noqa: E402
from test_sim_node_helpers import MS, NS, SimLink, best_effort, pwm, schedule_msg, stamp_ns, start_sim  # noqa: E402

GOAL_FACTOR = 20.0
GOAL_JITTER_P99_MS = 1.0
PWM_60 = pwm(60, 42)


def library_factor(sim_seconds: float) -> dict:
    """Real-time factor of the pure simulator, advancing in 5 ms chunks."""
    sim = Simulator()
    sim.submit(ScheduleRequest(0, 0.001, PWM_60, sequence=1))
    sim.advance(60 * MS)  # compile / load the kernel
    chunks = int(sim_seconds * 200)
    start = time.perf_counter()
    for k in range(1, chunks + 1):
        sim.advance(60 * MS + k * 5 * MS)
    wall = time.perf_counter() - start
    return {'sim_s': sim_seconds, 'wall_s': wall, 'real_time_factor': sim_seconds / wall}


def sleep_overshoot(seconds: float) -> dict:
    """The machine's floor for wake-up jitter: how late 1 ms sleeps of this process end (ms)."""
    late = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        start = time.perf_counter_ns()
        time.sleep(0.001)
        late.append((time.perf_counter_ns() - start - MS) / 1e6)
    return {'p50': float(np.percentile(late, 50)), 'p99': float(np.percentile(late, 99)), 'max': float(max(late))}


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s), from /proc."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def afap_factor(log_dir: pathlib.Path, sim_seconds: float, subscribe: tuple[str, ...], raw: bool) -> dict:
    """sim_node as fast as possible from a paused start to end_time; time from resume to end.

    subscribe: the topics this process takes ('state', 'tracking'); raw:
    serialized messages (as a recorder or a C++ node takes them) rather than
    Python messages. real_time_factor is simulated / wall seconds;
    cpu_real_time_factor is simulated seconds per CPU second of the node,
    what it reaches with a core to itself.
    """
    sim = start_sim(log_dir, publish_clock=True, real_time_factor=0.0, start_paused=True,
                    end_time=sim_seconds)
    client = TestClient('bench_sim')
    try:
        link = SimLink(client)
        counts = {'state': 0, 'tracking': 0}
        for msg_type, topic, key in ((CapsuleState, '/capsubot/state', 'state'),
                                     (Tracking, '/capsubot/tracking', 'tracking')):
            if key in subscribe:
                client.node.create_subscription(
                    msg_type, topic, lambda _, key=key: counts.__setitem__(key, counts[key] + 1),
                    best_effort(1000), raw=raw)
        link.send(schedule_msg(PWM_60))
        link.wait_diagnostics(lambda d: d['pending'] == '1@0.000000000', what='schedule queued')
        if subscribe:  # the node publishes only to matched subscribers: wait for the match
            time.sleep(1.0)
        warm = link.call(StepSimulation, 'step', StepSimulation.Request(periods=1))  # loads the kernel
        warm_s = warm.sim_time.sec + warm.sim_time.nanosec / NS
        cpu_before = cpu_seconds(sim.process.pid)
        started = time.monotonic()
        assert link.call(SetBool, 'pause', SetBool.Request(data=False)).success
        link.wait_diagnostics(lambda d: d['end_reached'] == 'True', timeout=300, what='end of run')
        ended = next(r for r, m in reversed(client.received['/diagnostics'])
                     if any(kv.key == 'end_reached' and kv.value == 'True' for kv in m.status[0].values))
        cpu = cpu_seconds(sim.process.pid) - cpu_before
        time.sleep(0.5)  # let the backlog of best-effort messages arrive
        received = dict(counts)
    finally:
        client.close()
        sim.stop()
    wall = ended - started
    run_s = sim_seconds - warm_s
    result = {'sim_s': run_s, 'wall_s': wall, 'real_time_factor': run_s / wall,
              'node_cpu_s': cpu, 'cpu_real_time_factor': run_s / cpu if cpu > 0 else None,
              'subscribed': list(subscribe), 'raw': raw}
    if subscribe:  # from 0, the warm-up step included
        result['received'] = received
        result['expected'] = {'state': int(round(sim_seconds * 1000)) + 1,
                              'tracking': int(round(sim_seconds * 240)) + 1}
    return result


def real_time_jitter(log_dir: pathlib.Path, seconds: float) -> dict:
    """State period jitter on the wall clock, seen by a subscriber and by the node itself."""
    sim = start_sim(log_dir, publish_clock=False)
    client = TestClient('bench_sim_rt')
    arrivals: list[tuple[int, int]] = []
    try:
        link = SimLink(client)
        client.node.create_subscription(CapsuleState, '/capsubot/state',
                                        lambda m: arrivals.append((time.time_ns(), stamp_ns(m))),
                                        best_effort(1000))
        link.wait_diagnostics(lambda d: d['mode'] == 'real_time', what='running')
        link.send(schedule_msg(PWM_60, start_ns=(time.time_ns() // (100 * MS) + 3) * 100 * MS))
        time.sleep(1.0)  # discovery and warm-up
        first = len(arrivals)
        diagnostics_before = len(client.received['/diagnostics'])
        time.sleep(seconds)
        window = arrivals[first:]
        statuses = [m.status[0] for _, m in client.received['/diagnostics'][diagnostics_before:]]
    finally:
        client.close()
        sim.stop()
    received = np.array([r for r, _ in window], dtype=np.int64)
    stamps = np.array([s for _, s in window], dtype=np.int64)
    intervals_ms = np.diff(received) / 1e6
    latency_ms = (received - stamps) / 1e6
    node_p50 = [float(kv.value) for s in statuses for kv in s.values if kv.key == 'state_lateness_p50_ms'
                and kv.value]
    node_p99 = [float(kv.value) for s in statuses for kv in s.values if kv.key == 'state_lateness_p99_ms'
                and kv.value]
    node_max = [float(kv.value) for s in statuses for kv in s.values if kv.key == 'state_lateness_max_ms'
                and kv.value]
    return {
        'seconds': seconds,
        'received': int(len(window)),
        'expected': int(seconds * 1000),
        'stamps_on_1ms_grid': bool(np.all(stamps % MS == 0)),
        'receive_interval_ms': {'p50': float(np.percentile(intervals_ms, 50)),
                                'p99': float(np.percentile(intervals_ms, 99)),
                                'max': float(intervals_ms.max())},
        'receive_jitter_ms': {'p50': float(np.percentile(np.abs(intervals_ms - 1.0), 50)),
                              'p99': float(np.percentile(np.abs(intervals_ms - 1.0), 99))},
        'receive_latency_ms': {'p50': float(np.percentile(latency_ms, 50)),
                               'p99': float(np.percentile(latency_ms, 99)),
                               'max': float(latency_ms.max())},
        'node_publish_lateness_ms': {'p50_median': float(np.median(node_p50)) if node_p50 else None,
                                     'p99_median': float(np.median(node_p99)) if node_p99 else None,
                                     'p99_worst': float(max(node_p99)) if node_p99 else None,
                                     'max': float(max(node_max)) if node_max else None,
                                     'windows': len(node_p99)},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sim-s', type=float, default=30.0, help='simulated seconds per as-fast-as-possible run')
    parser.add_argument('--real-time-s', type=float, default=10.0, help='wall seconds of the real-time run')
    args = parser.parse_args()

    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix='bench_sim_') as tmp:
        logs = pathlib.Path(tmp)
        results = {
            'library': library_factor(args.sim_s),
            'afap_no_subscriber': afap_factor(logs / 'none', args.sim_s, (), raw=False),
            'afap_tracking_subscriber': afap_factor(logs / 'tracking', args.sim_s, ('tracking',), raw=False),
            'afap_raw_subscriber': afap_factor(logs / 'raw', args.sim_s, ('state', 'tracking'), raw=True),
            'real_time': real_time_jitter(logs / 'rt', args.real_time_s),
            'sleep_overshoot_ms': sleep_overshoot(3.0),
        }
    jitter = results['real_time']
    node = jitter['node_publish_lateness_ms']
    results['goals'] = {
        'real_time_factor_min': GOAL_FACTOR,
        'real_time_factor_met': results['afap_raw_subscriber']['real_time_factor'] >= GOAL_FACTOR,
        'cpu_real_time_factor_met': (results['afap_raw_subscriber']['cpu_real_time_factor'] or 0) >= GOAL_FACTOR,
        'jitter_p99_ms_max': GOAL_JITTER_P99_MS,
        'node_jitter_met': (node['p99_median'] or math.inf) < GOAL_JITTER_P99_MS,
        'receive_jitter_met': jitter['receive_jitter_ms']['p99'] < GOAL_JITTER_P99_MS,
    }
    results['load_average_1min_before'] = load_before
    path = write_results('sim', results)

    rows = []
    for name in ('library', 'afap_no_subscriber', 'afap_tracking_subscriber', 'afap_raw_subscriber'):
        r = results[name]
        got = r.get('received')
        rows.append([name, r['sim_s'], r['wall_s'], r['real_time_factor'],
                     '-' if r.get('cpu_real_time_factor') is None else r['cpu_real_time_factor'],
                     f'{got["state"]}/{r["expected"]["state"]}' if got else '-',
                     f'{got["tracking"]}/{r["expected"]["tracking"]}' if got else '-'])
    print(format_table(['case', 'sim s', 'wall s', 'RTF', 'CPU RTF', 'state recv', 'tracking recv'], rows))
    print()
    print(format_table(['real time, state', 'p50 ms', 'p99 ms', 'max ms'], [
        ['node publish lateness', node['p50_median'], node['p99_median'], node['max']],
        ['receive interval', jitter['receive_interval_ms']['p50'], jitter['receive_interval_ms']['p99'],
         jitter['receive_interval_ms']['max']],
        ['|receive interval - 1 ms|', jitter['receive_jitter_ms']['p50'], jitter['receive_jitter_ms']['p99'], '-'],
        ['receive latency', jitter['receive_latency_ms']['p50'], jitter['receive_latency_ms']['p99'],
         jitter['receive_latency_ms']['max']],
        ['baseline: 1 ms sleep overshoot', *results['sleep_overshoot_ms'].values()],
    ]))
    print(f'received {jitter["received"]}/{jitter["expected"]} states in {jitter["seconds"]:g} s; '
          f'goals {results["goals"]}; load average {load_before:.2f} before')
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
