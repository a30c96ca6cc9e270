"""Benchmark of the `recorder` node: throughput, the whole suite on 2 cores, and what a SIGKILL takes.

throughput  Small messages (capsubot_msgs/Tracking, 44 bytes of CDR) are published at 1 kHz
            on each of N topics by a publisher process to the installed recorder (its own
            process, recording /bench/.*); N grows step by step (5, 10, 20, 30, 40 topics,
            i.e. 5 000 to 40 000 msg/s) until the bag holds fewer messages than were
            published (a drop) or the publisher cannot keep the rate. For each step: the
            rate asked for and achieved, messages published and written, drops, and the
            recorder's CPU time per message. Baseline, measured in the same run at the
            largest rate: a receive-only subscriber (raw callbacks that only count), i.e.
            what DDS + rclpy deliver on this machine without any writing.
            Goal: >= 20 000 msg/s with no drops.
suite       `capsubot up --record` in real time (recorder, simulator with the 1 kHz state
            and 240 Hz tracking, driver, controller), every process on 2 cores (CPU
            affinity when the machine has more), driving a +/- velocity profile for
            --suite-seconds: per topic what the recorder received, wrote and dropped (its
            report in metadata.yaml), the missing samples found from the state and tracking
            stamps, the CPU time of every node and the recorder's CPU per message. Baseline
            in the same run: a receive-only process taking state and tracking as the
            recorder does (raw, polled) without writing anything, beside the suite.
            Goal: 0 drops on every topic.
sigkill     A recorder with its default flush policy records the state-like 1 kHz + 240 Hz
            topics of a publisher process and is killed (SIGKILL) at a random moment,
            --kills times: how many seconds of messages before the kill are not in the
            recovered bag. Baseline in the same run: the same with flush_interval 1.0 s
            (the previous default). Goal: at most 0.25 s.

JSON: bench/results/recorder.json. CPU per message counts a process's CPU over a window
divided by the messages in it (idle work such as topic discovery included).

    python bench/bench_recorder.py [--seconds 4] [--topics 5,10,20,30,40] [--suite-seconds 20]
                                   [--kills 6] [--cases throughput,suite,sigkill]
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

from _common import format_table, write_results
from capsubot_bag.recording import SUBSCRIPTION_DEPTH

ROOT = pathlib.Path(__file__).resolve().parents[1]

RATE_HZ = 1000.0
GOAL = 20_000
PREFIX = '/bench/topic_'


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc)."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


# -- child roles -------------------------------------------------------------------

def publish(topics: int, rate: float, seconds: float) -> None:
    """Publisher process: wait for a subscriber on every topic, then publish at `rate` per topic."""
    import rclpy
    from rclpy.qos import QoSProfile

    from capsubot_msgs.msg import Tracking

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=1000)  # reliable; room for the bursts a descheduled publisher catches up with
    publishers = [node.create_publisher(Tracking, f'{PREFIX}{i}', qos) for i in range(topics)]
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'no subscriber'}), flush=True)
            return
        time.sleep(0.05)
    time.sleep(0.5)
    print('publishing', flush=True)
    message = Tracking()
    message.header.frame_id = 'rail'
    counts = [0] * topics
    start = time.perf_counter()
    tick = 0
    total_ticks = int(seconds * rate)
    while tick < total_ticks:
        due = min(total_ticks, int((time.perf_counter() - start) * rate) + 1)
        while tick < due:
            message.housing = float(tick)
            for index, publisher in enumerate(publishers):
                publisher.publish(message)
                counts[index] += 1
            tick += 1
        ahead = tick / rate - (time.perf_counter() - start)
        if ahead > 0.0005:
            time.sleep(ahead - 0.0002)
    elapsed = time.perf_counter() - start
    time.sleep(1.0)  # let the last samples be delivered before the publishers go
    print(json.dumps({'published': sum(counts), 'per_topic': counts, 'seconds': elapsed,
                      'achieved_rate': sum(counts) / elapsed}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def receive(topics: int, seconds: float) -> None:
    """Baseline process: raw subscriptions that only count, for `seconds`."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile

    from capsubot_msgs.msg import Tracking

    rclpy.init()
    node = rclpy.create_node('bench_receiver')
    counts = [0] * topics

    def counter(index):
        def callback(_data):
            counts[index] += 1
        return callback
    depth = QoSProfile(depth=SUBSCRIPTION_DEPTH)  # as the recorder's
    subscriptions = [node.create_subscription(Tracking, f'{PREFIX}{i}', counter(i), depth, raw=True)
                     for i in range(topics)]
    executor = EventsExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    print(json.dumps({'received': sum(counts), 'subscriptions': len(subscriptions)}), flush=True)


# -- the benchmark -----------------------------------------------------------------------

def _child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True)


def _result(process: subprocess.Popen, timeout: float) -> dict:
    out, _ = process.communicate(timeout=timeout)
    return json.loads(out.strip().splitlines()[-1])


def run_step(topics: int, seconds: float, workdir: pathlib.Path) -> dict:
    from capsubot_bag import rosbag2
    from support.processes import NodeProcess

    bag = workdir / f'bag_{topics}'
    recorder = NodeProcess.node('capsubot_bag', 'recorder', workdir, log_name=f'recorder_{topics}',
                                parameters={'output': str(bag), 'regex': '^/bench/',
                                            'discovery_interval': 0.05})
    with recorder:
        publisher = _child('--publish', str(topics), str(RATE_HZ), str(seconds))
        first_line = publisher.stdout.readline()  # 'publishing', once every topic is matched
        if not first_line.startswith('publishing'):
            publisher.wait(timeout=30)
            raise RuntimeError(f'{topics} topics: publisher said {first_line!r}\n{recorder.output()}')
        cpu_before = _cpu_seconds(recorder.process.pid)
        published = _result(publisher, timeout=seconds + 90)
        cpu = _cpu_seconds(recorder.process.pid) - cpu_before
        recorder.stop(signal.SIGINT, timeout=60.0)
    information = rosbag2.read_metadata(bag)
    written = information['message_count'] if information else 0
    target = topics * RATE_HZ
    return {
        'topics': topics, 'target_rate': target, 'achieved_rate': published['achieved_rate'],
        'published': published['published'], 'written': written,
        'dropped': published['published'] - written, 'zero_drops': written == published['published'],
        'publisher_kept_rate': published['achieved_rate'] >= 0.95 * target,
        'recorder_cpu_us_per_message': 1e6 * cpu / max(1, written),
        'recorder_cpu_share': cpu / (published['seconds'] + 1.0),
        'bag_bytes': sum(p.stat().st_size for p in bag.glob('*.mcap')),
        'load_average_1min': os.getloadavg()[0],
    }


def run_baseline(topics: int, seconds: float) -> dict:
    receiver = _child('--receive', str(topics), str(seconds + 12.0))
    time.sleep(1.0)
    publisher = _child('--publish', str(topics), str(RATE_HZ), str(seconds))
    published = _result(publisher, timeout=seconds + 90)
    received = _result(receiver, timeout=seconds + 60)
    return {'topics': topics, 'achieved_rate': published.get('achieved_rate'),
            'published': published.get('published'), 'received': received['received'],
            'dropped': (published.get('published') or 0) - received['received']}


def receive_polled(seconds: float) -> None:
    """Suite baseline process: takes /capsubot/state and /capsubot/tracking raw every 20 ms, as
    the recorder does, and only counts; prints its message count and CPU time at the end."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from capsubot_msgs.msg import CapsuleState, Tracking

    rclpy.init()
    node = rclpy.create_node('bench_receive_polled')
    qos = QoSProfile(depth=SUBSCRIPTION_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
    subscriptions = [node.create_subscription(t, n, lambda _m: None, qos, raw=True)
                     for t, n in ((CapsuleState, '/capsubot/state'), (Tracking, '/capsubot/tracking'))]
    import struct
    count = 0
    stamps: dict[str, list[int]] = {s.topic_name: [] for s in subscriptions}
    cpu_start = time.process_time()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for subscription in subscriptions:
            with subscription.handle:
                while (item := subscription.handle.take_message(subscription.msg_type, True)) is not None:
                    count += 1
                    sec, nanosec = struct.unpack_from('<iI', item[0], 4)
                    stamps[subscription.topic_name].append(sec * 10 ** 9 + nanosec)
        time.sleep(0.02)
    cpu = time.process_time() - cpu_start
    gaps = {}
    for topic, values in stamps.items():
        values.sort()
        steps = [b - a for a, b in itertools.pairwise(values)]
        period = sorted(steps)[len(steps) // 2] if steps else 0
        gaps[topic] = [[a * 1e-9, (b - a) * 1e-9] for a, b in itertools.pairwise(values)
                       if period and b - a > 1.5 * period]
    print(json.dumps({'received': count, 'cpu_s': cpu, 'seconds': seconds, 'gaps': gaps}), flush=True)


def publish_state_like(seconds: float) -> None:
    """SIGKILL case publisher: CapsuleState at 1 kHz and Tracking at 240 Hz (best effort, as the
    simulator publishes), stamped with the wall clock, until killed or `seconds` have passed."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from capsubot_msgs.msg import CapsuleState, Tracking

    rclpy.init()
    node = rclpy.create_node('bench_state_publisher')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    state_pub = node.create_publisher(CapsuleState, '/bench/state', qos)
    tracking_pub = node.create_publisher(Tracking, '/bench/tracking', qos)
    while state_pub.get_subscription_count() == 0:
        time.sleep(0.02)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    print('publishing', flush=True)
    state, tracking = CapsuleState(), Tracking()
    published: list[int] = []
    start = time.monotonic()
    k = j = 0
    while time.monotonic() - start < seconds and not stop:
        elapsed = time.monotonic() - start
        while k < elapsed * 1000:
            stamp = time.time_ns()
            state.header.stamp.sec, state.header.stamp.nanosec = divmod(stamp, 10 ** 9)
            state_pub.publish(state)
            published.append(stamp)
            k += 1
        while j < elapsed * 240:
            tracking.header.stamp = state.header.stamp
            tracking_pub.publish(tracking)
            j += 1
        time.sleep(0.0005)
    print(json.dumps({'published_ns': published[-5000:]}), flush=True)


# -- suite and SIGKILL cases -------------------------------------------------------------------

def _pin_to_two_cores() -> list[int]:
    """Keep this process and its children on 2 CPUs (the target machine); the CPUs used."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) > 2:
        os.sched_setaffinity(0, set(cpus[:2]))
    return sorted(os.sched_getaffinity(0))


def _pid_of(log: str, name: str) -> int | None:
    import re
    match = re.search(rf'{name} is up \(pid (\d+)\)', log)
    return int(match.group(1)) if match else None


def run_suite(seconds: float, workdir: pathlib.Path) -> dict:
    """`capsubot up --record` in real time with a driving profile; drops, gaps and CPU."""
    from capsubot_bag import rosbag2
    from capsubot_bag.analysis.health import stamp_gaps
    from capsubot_bag.recording import RECORDING_REPORT_KEY
    from support.processes import NodeProcess, wait_for

    bag = workdir / 'suite_bag'
    up = NodeProcess(['capsubot', 'up', '--record', str(bag)], workdir / 'suite_up.log')
    nodes = ('recorder', 'sim_node', 'driver_node', 'controller_node')
    with up:
        wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 300,
                 what='capsubot up ready')
        if up.returncode is not None:
            raise RuntimeError(f'capsubot up ended: {up.output()[-2000:]}')
        pids = {name: _pid_of(up.output(), name) for name in nodes}
        baseline = _child('--receive-polled', str(seconds + 4.0))
        time.sleep(2.0)
        half = seconds / 2 - 1.0
        profile = f'+0.012:{half:.1f},0:2,-0.012:{half:.1f}'
        cpu_before = {name: _cpu_seconds(pid) for name, pid in pids.items()}
        started = time.monotonic()
        load_before = os.getloadavg()[0]
        drive = subprocess.run(['capsubot', 'drive', '--profile', profile, '--wait-for', 'controller_node',
                                '--wait-for', 'recorder'], capture_output=True, text=True, timeout=seconds + 120)
        window = time.monotonic() - started
        cpu = {name: _cpu_seconds(pid) - cpu_before[name] for name, pid in pids.items()}
        load = (load_before + os.getloadavg()[0]) / 2
        received_baseline = _result(baseline, timeout=seconds + 60)
        if drive.returncode != 0:
            raise RuntimeError(f'capsubot drive failed: {drive.stdout}{drive.stderr}')
        up.stop(signal.SIGINT, timeout=60)
    report = json.loads(rosbag2.read_metadata(bag)['custom_data'][RECORDING_REPORT_KEY])
    gaps = {g.topic: g for g in stamp_gaps(bag)}
    recorder_gaps = {name: [[a, d] for a, d, _ in g.gaps] for name, g in gaps.items()}
    stamps_per_s = sum(1 / g.period_s for g in gaps.values())
    recorder_messages = stamps_per_s * window  # state + tracking dominate; others are counted below
    topics = {t['topic']: t for t in report['topics']}
    total_rate = sum(t['written'] for t in topics.values()) / max(1e-9, sum(
        g.last_s - g.first_s for g in gaps.values()) / max(1, len(gaps)))
    return {
        'seconds_driving': window, 'load_average_1min': load,
        'topics': {name: {'received': t['received'], 'written': t['written'], 'dropped': t['dropped'],
                          'dropped_by_reason': {k: v for k, v in t['dropped_by_reason'].items() if v},
                          'sent_before_matching': t['sent_before_matching']}
                   for name, t in topics.items()},
        'dropped_total': report['totals']['dropped'],
        'stamp_gaps': {name: {'messages': g.messages, 'gaps': len(g.gaps), 'missing': g.missing,
                              'largest_gap_ms': 1e3 * g.largest_s, 'at': recorder_gaps[name]}
                       for name, g in gaps.items()},
        'zero_drops': report['totals']['dropped'] == 0 and all(not g.missing for g in gaps.values()),
        'cpu_s': cpu, 'cpu_share': {name: c / window for name, c in cpu.items()},
        'messages_per_s': total_rate,
        'recorder_cpu_us_per_message': 1e6 * cpu['recorder'] / max(1.0, total_rate * window),
        'baseline_receive_only': {
            'received': received_baseline['received'], 'gaps': received_baseline['gaps'],
            'cpu_us_per_message': 1e6 * received_baseline['cpu_s'] / max(1, received_baseline['received']),
            'expected_state_tracking_messages': recorder_messages},
    }


def run_kills(kills: int, flush_interval: float, workdir: pathlib.Path) -> list[float]:
    """Per kill: the messages published before a SIGKILL that are missing from the recovered
    bag, in seconds of the 1 kHz topic (what the publisher sent, not its stamps: a publisher
    that was itself descheduled before the kill sent nothing meanwhile)."""
    import random
    import struct

    from capsubot_bag import rosbag2
    from support.processes import NodeProcess

    losses = []
    for index in range(kills):
        bag = workdir / f'kill_{flush_interval:g}_{index}'
        recorder = NodeProcess.node('capsubot_bag', 'recorder', workdir, log_name=bag.name, parameters={
            'output': str(bag), 'regex': '^/bench/', 'discovery_interval': 0.05,
            'flush_interval': flush_interval})
        with recorder:
            publisher = _child('--publish-state-like', '60')
            try:
                assert publisher.stdout.readline().startswith('publishing')
                time.sleep(2.0 + random.uniform(0.0, 1.0))
                killed_at = time.time_ns()
                recorder.send_signal(signal.SIGKILL)
                recorder.wait(10.0)
            finally:
                publisher.terminate()
                published = _result(publisher, timeout=30)['published_ns']
        rosbag2.recover(bag)
        recorded = {sec * 10 ** 9 + nanosec for sec, nanosec in
                    (struct.unpack_from('<iI', m.data, 4) for m in rosbag2.read_messages(bag, ['/bench/state']))}
        missing = [t for t in published if t < killed_at and t not in recorded]
        losses.append(len(missing) / 1000.0)
    return losses


def run_throughput(seconds: float, topic_counts: list[int], workdir: pathlib.Path) -> dict:
    steps = []
    for topics in topic_counts:
        step = run_step(topics, seconds, workdir)
        steps.append(step)
        print(f'{topics} topics: {step["written"]}/{step["published"]} written at '
              f'{step["achieved_rate"]:.0f} msg/s', flush=True)
        if not step['zero_drops'] or not step['publisher_kept_rate']:
            break
    clean = [s for s in steps if s['zero_drops']]
    best = max(clean, key=lambda s: s['achieved_rate'], default=None)
    baseline = run_baseline(steps[-1]['topics'], seconds)
    limited_by = None
    if steps and steps[-1]['zero_drops'] and not steps[-1]['publisher_kept_rate']:
        limited_by = 'publisher (this machine could not publish faster)'
    elif steps and steps[-1]['zero_drops']:
        limited_by = 'largest step asked for'
    elif steps:
        limited_by = 'recorder drops'
    return {
        'message_type': 'capsubot_msgs/msg/Tracking', 'rate_per_topic_hz': RATE_HZ,
        'seconds_per_step': seconds, 'steps': steps,
        'max_zero_drop_rate': best['achieved_rate'] if best else 0.0,
        'max_zero_drop_topics': best['topics'] if best else 0,
        'limited_by': limited_by, 'goal_msg_per_s': GOAL,
        # Met when a step asking for >= GOAL msg/s, which the publisher kept (>= 95 %), lost nothing.
        'goal_met': any(s['zero_drops'] and s['publisher_kept_rate'] and s['target_rate'] >= GOAL
                        for s in steps),
        'baseline_receive_only': baseline,
    }


def _print_throughput(result: dict) -> None:
    steps, baseline = result['steps'], result['baseline_receive_only']
    print(format_table(
        ['topics', 'asked msg/s', 'achieved msg/s', 'published', 'written', 'dropped', 'cpu us/msg'],
        [[s['topics'], s['target_rate'], s['achieved_rate'], s['published'], s['written'], s['dropped'],
          s['recorder_cpu_us_per_message']] for s in steps]))
    print(f'baseline (receive only, {baseline["topics"]} topics): {baseline["received"]}/'
          f'{baseline["published"]} received')
    print(f'largest rate with zero drops: {result["max_zero_drop_rate"]:.0f} msg/s '
          f'({result["max_zero_drop_topics"]} topics; limited by {result["limited_by"]}); goal {GOAL}: '
          f'{"met" if result["goal_met"] else "not met"}')


def _print_suite(result: dict) -> None:
    print(format_table(
        ['topic', 'received', 'written', 'dropped', 'sent before matching'],
        [[name, t['received'], t['written'], t['dropped'], t['sent_before_matching']]
         for name, t in sorted(result['topics'].items())]))
    baseline_gaps = result['baseline_receive_only']['gaps']
    for name, gaps in result['stamp_gaps'].items():
        print(f'{name}: {gaps["messages"]} stamps, {gaps["gaps"]} gaps, {gaps["missing"]} missing '
              f'(at {gaps["at"]}); receive-only baseline: gaps at {baseline_gaps.get(name)}')
    print(format_table(['process', 'cpu s', 'share of a core'],
                       [[name, cpu, result['cpu_share'][name]] for name, cpu in result['cpu_s'].items()]))
    baseline = result['baseline_receive_only']
    print(f'recorder: {result["recorder_cpu_us_per_message"]:.1f} us CPU per message at '
          f'{result["messages_per_s"]:.0f} msg/s; receive-only baseline '
          f'{baseline["cpu_us_per_message"]:.1f} us per message; load {result["load_average_1min"]:.2f}; '
          f'zero drops: {result["zero_drops"]}')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=4.0, help='publishing time per throughput step')
    parser.add_argument('--topics', default='5,10,20,30,40', help='topic counts, 1 kHz each')
    parser.add_argument('--suite-seconds', type=float, default=20.0, help='driving time of the suite case')
    parser.add_argument('--kills', type=int, default=6, help='SIGKILLs per flush policy')
    parser.add_argument('--cases', default='throughput,suite,sigkill')
    parser.add_argument('--publish', nargs=3, metavar=('TOPICS', 'RATE', 'SECONDS'), help=argparse.SUPPRESS)
    parser.add_argument('--receive', nargs=2, metavar=('TOPICS', 'SECONDS'), help=argparse.SUPPRESS)
    parser.add_argument('--receive-polled', type=float, metavar='SECONDS', help=argparse.SUPPRESS)
    parser.add_argument('--publish-state-like', type=float, metavar='SECONDS', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish:
        publish(int(args.publish[0]), float(args.publish[1]), float(args.publish[2]))
        return 0
    if args.receive:
        receive(int(args.receive[0]), float(args.receive[1]))
        return 0
    if args.receive_polled:
        receive_polled(args.receive_polled)
        return 0
    if args.publish_state_like:
        publish_state_like(args.publish_state_like)
        return 0

    from capsubot_bag.recording import DEFAULT_FLUSH_INTERVAL
    cases = {c.strip() for c in args.cases.split(',') if c.strip()}
    started = time.monotonic()
    result: dict = {'cpus': _pin_to_two_cores()}
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as directory:
        workdir = pathlib.Path(directory)
        if 'throughput' in cases:
            result['throughput'] = run_throughput(args.seconds, [int(t) for t in args.topics.split(',')], workdir)
            _print_throughput(result['throughput'])
        if 'suite' in cases:
            result['suite'] = run_suite(args.suite_seconds, workdir)
            _print_suite(result['suite'])
        if 'sigkill' in cases:
            policies = {}
            for flush_interval in (DEFAULT_FLUSH_INTERVAL, 1.0):
                losses = run_kills(args.kills, flush_interval, workdir)
                policies[f'{flush_interval:g}'] = {'losses_s': losses, 'max_loss_s': max(losses),
                                                   'mean_loss_s': sum(losses) / len(losses)}
            result['sigkill'] = {'default_flush_interval_s': DEFAULT_FLUSH_INTERVAL, 'goal_max_loss_s': 0.25,
                                 'policies': policies,
                                 'goal_met': policies[f'{DEFAULT_FLUSH_INTERVAL:g}']['max_loss_s'] <= 0.25}
            print(format_table(['flush_interval s', 'kills', 'mean loss s', 'max loss s'],
                               [[name, len(p['losses_s']), p['mean_loss_s'], p['max_loss_s']]
                                for name, p in policies.items()]))
    result['wall_s'] = time.monotonic() - started
    path = write_results('recorder', result)
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
