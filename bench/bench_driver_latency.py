"""Latency of driver_node on loopback: PWM command -> schedule, and -> list running.

Starts the supply emulator (tests/support/instruments/supply_emulator.py) and driver_node
with the scpi backend, each in its own process, and measures (wall clock,
time.time_ns on one machine):

- command_to_schedule: PwmCommand published -> VoltageSchedule received by
  this process (DDS both ways plus the driver's decision), for changes while
  a list runs;
- command_to_list_running: PwmCommand published from a stopped output -> the
  emulator executing *TRG (its own timestamp), i.e. DDS + decision + SCPI
  upload + the schedule_lead_time the driver waits by design;
- trigger_lateness: *TRG on the emulator minus the schedule's start_time
  (how well the instrument follows the published schedule; changes wait for
  the next period boundary, so this is the figure for them);
- baselines measured in the same run: one-way DDS latency between two rclpy
  contexts of this process, and a SCPI `*IDN?` round trip through pyvisa.

Goal: p99 < 10 ms for the first two. JSON: bench/results/driver_latency.json.

    python bench/bench_driver_latency.py [--samples 100]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import threading
import time

import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from _common import format_table, write_results
from capsubot_driver.scpi import VisaSettings, VisaTransport
from capsubot_msgs.msg import PwmCommand, SupplyState, VoltageSchedule
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import NodeProcess, wait_for
from support.ros.client import TestClient

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
PERIOD, DUTY = 0.06, 0.7


def stats_ms(samples_ns: list[int]) -> dict:
    values = np.asarray(samples_ns, dtype=float) / 1e6
    return {'n': int(values.size), 'p50_ms': float(np.percentile(values, 50)),
            'p99_ms': float(np.percentile(values, 99)), 'max_ms': float(values.max()),
            'mean_ms': float(values.mean())}


def time_ns_of(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class ScheduleWatcher:
    """Receives schedules; records (receive time, message) in order and wakes waiters."""

    def __init__(self, client: TestClient):
        self.condition = threading.Condition()
        self.received: list[tuple[int, VoltageSchedule]] = []
        client.node.create_subscription(VoltageSchedule, '/capsubot/schedule', self._on, LATCHED)

    def _on(self, msg: VoltageSchedule) -> None:
        now = time.time_ns()
        with self.condition:
            self.received.append((now, msg))
            self.condition.notify_all()

    def wait_amplitude(self, amplitude: float, after: int, timeout: float = 5.0):
        def found():
            return next(((t, m) for t, m in self.received[after:]
                         if m.output_enabled and m.amplitude == amplitude), None)
        with self.condition:
            result = self.condition.wait_for(found, timeout)
        if result is None:
            raise TimeoutError(f'no schedule with amplitude {amplitude}')
        return result

    def count(self) -> int:
        with self.condition:
            return len(self.received)


def publish(publisher, amplitude: float) -> int:
    msg = PwmCommand(period=PERIOD, duty=DUTY, amplitude=amplitude)
    sent = time.time_ns()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(sent, 1_000_000_000)
    publisher.publish(msg)
    return sent


def wait_trigger(emulator: SupplyEmulator, count: int, not_before_ns: int,
                 timeout: float = 5.0) -> dict:
    """The emulator state once its trigger count reaches `count` (the *TRG time is its own)."""
    delay = (not_before_ns - time.time_ns()) / 1e9 + 0.001
    if delay > 0:
        time.sleep(delay)  # polling sooner would only load the emulator during the upload
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = emulator.state()
        if state['trigger_count'] >= count and state['running']:
            return state
        time.sleep(0.005)
    raise TimeoutError('list did not start on the emulator')


def dds_baseline(samples: int) -> list[int]:
    """One-way latency between two rclpy contexts (participants) of this process."""
    sender, receiver = TestClient('bench_ping_sender'), TestClient('bench_ping_receiver')
    arrivals: dict[float, int] = {}
    receiver.node.create_subscription(
        PwmCommand, '/bench/ping', lambda m: arrivals.setdefault(m.amplitude, time.time_ns()),
        RELIABLE)
    publisher = sender.publisher(PwmCommand, '/bench/ping', RELIABLE)
    sender.wait_for_subscribers(publisher, timeout=20)
    time.sleep(0.5)
    latencies = []
    try:
        for index in range(samples):
            sent = publish(publisher, float(index))
            wait_for(lambda i=float(index): i in arrivals, 5, interval=0.0005, what='ping')
            latencies.append(arrivals[float(index)] - sent)
            time.sleep(0.01)
    finally:
        sender.close()
        receiver.close()
    return latencies


def scpi_baseline(emulator: SupplyEmulator, samples: int) -> list[int]:
    transport = VisaTransport(VisaSettings(resource=emulator.resource, timeout=2.0))
    transport.open()
    latencies = []
    try:
        for _ in range(samples):
            start = time.perf_counter_ns()
            transport.query('*IDN?')
            latencies.append(time.perf_counter_ns() - start)
    finally:
        transport.close()
    return latencies


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=100, help='measurements per figure')
    args = parser.parse_args(argv)
    log_dir = pathlib.Path(tempfile.mkdtemp(prefix='bench_driver_'))
    load_before = os.getloadavg()[0]
    # The 2 ms lead of the published figures (the driver's default is 30 ms), and the
    # longest command watchdog: the loops below send one command per measurement.
    parameters = {'backend': 'scpi', 'autostart': True, 'command_timeout': 1.0,
                  'schedule_lead_time': 0.002}
    with SupplyEmulator(log_dir) as emulator:
        parameters['resource'] = emulator.resource
        driver = NodeProcess.node('capsubot_driver', 'driver_node', log_dir, parameters=parameters)
        client = TestClient('bench_driver_latency')
        states: list[SupplyState] = []
        client.node.create_subscription(SupplyState, '/capsubot/supply_state', states.append, LATCHED)
        watcher = ScheduleWatcher(client)
        publisher = client.publisher(PwmCommand, '/capsubot/pwm', RELIABLE)
        with driver:
            client.wait_for_subscribers(publisher, timeout=30)
            wait_for(lambda: states and states[-1].connected and states[-1].state == 'active',
                     30, what='driver connected and active')
            time.sleep(0.5)
            to_running, start_lateness = [], []
            for index in range(args.samples):
                amplitude = 5.0 + 0.01 * index
                triggers = emulator.state()['trigger_count']
                sent = publish(publisher, amplitude)
                _, schedule = watcher.wait_amplitude(amplitude, 0)
                state = wait_trigger(emulator, triggers + 1, time_ns_of(schedule.start_time))
                triggered_ns = round(state['triggered_at'] * 1e9)
                to_running.append(triggered_ns - sent)
                start_lateness.append(triggered_ns - time_ns_of(schedule.start_time))
                publish(publisher, 0.0)
                wait_for(lambda: not emulator.state()['output'], 5, interval=0.005, what='stop')
                time.sleep(0.02)
            triggers = emulator.state()['trigger_count']
            publish(publisher, 4.0)
            wait_trigger(emulator, triggers + 1, time.time_ns())
            to_schedule, change_lateness = [], []
            for index in range(args.samples):
                amplitude = 8.0 + 0.01 * index
                before = watcher.count()
                triggers = emulator.state()['trigger_count']
                sent = publish(publisher, amplitude)
                received_ns, schedule = watcher.wait_amplitude(amplitude, before)
                to_schedule.append(received_ns - sent)
                state = wait_trigger(emulator, triggers + 1, time_ns_of(schedule.start_time))
                change_lateness.append(round(state['triggered_at'] * 1e9)
                                       - time_ns_of(schedule.start_time))
                time.sleep(0.005)
            publish(publisher, 0.0)
            time.sleep(0.2)
        client.close()
        idn = scpi_baseline(emulator, args.samples)
    ping = dds_baseline(args.samples)
    results = {
        'samples': args.samples,
        'machine_note': 'loopback, one host; wall clock time.time_ns shared by all processes',
        'cpu_count': os.cpu_count(), 'load_average_1min': [load_before, os.getloadavg()[0]],
        'driver_parameters': {**parameters, 'resource': 'emulator TCPIP SOCKET on 127.0.0.1'},
        'pwm': {'period_s': PERIOD, 'duty': DUTY},
        'command_to_schedule': stats_ms(to_schedule),
        'command_to_list_running': stats_ms(to_running),
        'trigger_lateness_from_stopped': stats_ms(start_lateness),
        'trigger_lateness_on_change': stats_ms(change_lateness),
        'baseline_dds_one_way': stats_ms(ping),
        'baseline_scpi_idn_round_trip': stats_ms(idn),
        'goal_p99_ms': 10.0,
    }
    results['goal_met'] = (results['command_to_schedule']['p99_ms'] < 10.0
                           and results['command_to_list_running']['p99_ms'] < 10.0)
    output = write_results('driver_latency', results)
    figures = ('command_to_schedule', 'command_to_list_running', 'trigger_lateness_from_stopped',
               'trigger_lateness_on_change', 'baseline_dds_one_way', 'baseline_scpi_idn_round_trip')
    print(format_table(['figure', 'p50 ms', 'p99 ms', 'max ms'],
                       [[key, results[key]['p50_ms'], results[key]['p99_ms'],
                         results[key]['max_ms']] for key in figures]))
    print(f'goal p99 < 10 ms: {"met" if results["goal_met"] else "NOT met"} '
          f'(load average {load_before:.1f} on {os.cpu_count()} CPUs); wrote {output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
