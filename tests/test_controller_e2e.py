"""End to end in simulated time, every node in its own process (issue 5):
sim_node (publish_clock) -> driver_node (sim backend) -> controller_node, /cmd_vel
from the test. The velocity is measured here, independently of the controller,
from the simulator's /capsubot/state (exact housing position x) over whole PWM
periods of the schedule the driver published.
"""
import math
import random
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from capsubot_bringup.plan import sim_time_schedule_lead
from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import VelocityChooser
from capsubot_msgs.msg import CapsuleState, ControllerStatus, VoltageSchedule
from support.processes import NodeProcess, wait_for
from support.ros.client import TestClient

pytestmark = [pytest.mark.e2e, pytest.mark.flaky(reruns=1)]  # rerun once: see conftest.py

RTF = 4.0              # simulated seconds per wall second
OPEN_LOOP_RUN = 8.0    # s of simulated time per open-loop command
SETTLE = 3.0           # s excluded at the start of an open-loop run
CLOSED_LOOP_RUN = 24.0  # s of simulated time observed per closed-loop command
# s: the closed-loop velocity is averaged over the whole PWM periods spanning this (32 at the
# fastest period, ~45 mm of travel at half speed). The controller alternates two neighbouring
# duties period by period; on this shared machine the chain sometimes runs a few tenths of a
# simulated second behind the simulator (its schedules start late), which shifts that pattern
# and moves 2 s averages by up to ~3 % now and then.
WINDOW = 4.0
MU_MAP = 0.29

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
SCHEDULE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def default_map(tmp_path_factory):
    """The default map (20..200 ms on 1 ms, Table 1, 12 V), built into the test's folder."""
    path = tmp_path_factory.mktemp('map') / 'default.npz'
    return vm.build(jobs=2).save(path)


class Suite:
    """The three nodes, the test's /cmd_vel stream and its recordings."""

    def __init__(self, tmp_path, client, map_file, sim_mu):
        self.client = client
        self.states = []  # (t s, x m)
        self.lock = threading.Lock()
        client.node.create_subscription(CapsuleState, '/capsubot/state', self._on_state,
                                        STATE_QOS)
        client.collect(VoltageSchedule, '/capsubot/schedule', SCHEDULE_QOS)
        client.collect(ControllerStatus, '/capsubot/controller_status')
        self.cmd_vel = client.publisher(Twist, '/cmd_vel', 10)
        self.velocity = None
        self.processes = [
            NodeProcess.node('capsubot_sim', 'sim_node', tmp_path, parameters={
                'publish_clock': True, 'real_time_factor': RTF, 'model.mu': sim_mu,
                'state_rate': 200.0}),
            NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, parameters={
                'backend': 'sim', 'autostart': True, 'use_sim_time': True,
                'command_timeout': 2.0, 'schedule_lead_time': sim_time_schedule_lead(RTF)}),
            NodeProcess.node('capsubot_controller', 'controller_node', tmp_path, parameters={
                'use_sim_time': True, 'map_file': str(map_file), 'command_timeout': 0.0}),
        ]
        for process in self.processes:
            process.start()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drive, daemon=True)
        self._thread.start()

    def _on_state(self, message):
        stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        with self.lock:
            self.states.append((stamp, message.x))

    def _drive(self):
        while not self._stop.is_set():
            if self.velocity is not None:
                message = Twist()
                message.linear.x = float(self.velocity)
                self.cmd_vel.publish(message)
            time.sleep(0.05)

    def now(self) -> float:
        """Simulated time (s) of the latest state received."""
        with self.lock:
            return self.states[-1][0] if self.states else 0.0

    def wait_until(self, sim_time: float) -> None:
        timeout = 60 + 3 * (sim_time - self.now()) / RTF
        wait_for(lambda: self.now() >= sim_time or self._died(), timeout,
                 what=f'simulated time {sim_time:.1f} s')
        assert not self._died(), self._died()

    def _died(self) -> str:
        return next((f'{p.command[0]} exited:\n{p.output()[-2000:]}' for p in self.processes
                     if p.returncode is not None), '')

    def wait_ready(self) -> None:
        """Until the simulator runs, the controller publishes its status and hears /cmd_vel."""
        wait_for(lambda: (self.now() > 0 and self.client.messages('/capsubot/controller_status')
                          and self.client.node.count_publishers('/clock')) or self._died(),
                 60, what='simulator and controller')
        assert not self._died(), self._died()
        self.client.wait_for_subscribers(self.cmd_vel, 1, timeout=30)
        self.check_alone()

    def check_alone(self) -> None:
        """Only this suite's simulator publishes /clock and states on the domain."""
        for topic in ('/clock', '/capsubot/state'):
            count = self.client.node.count_publishers(topic)
            assert count == 1, f'{count} publishers on {topic}: another suite shares the domain'
        with self.lock:
            times = [t for t, _ in self.states]
        assert all(b > a for a, b in zip(times, times[1:], strict=False)), 'simulated time went back'

    def drive(self, velocity: float, seconds: float) -> tuple[float, float]:
        """Command `velocity` until `seconds` of simulated time after the schedule it causes
        starts; (start of that schedule, end) in s."""
        issued = self.now()
        count = len(self.client.messages('/capsubot/schedule'))

        def first_schedule():
            return next((s for s in self.client.messages('/capsubot/schedule')[count:]
                         if s.output_enabled and s.header.stamp.sec + s.header.stamp.nanosec
                         * 1e-9 >= issued), None)
        self.check_alone()
        self.velocity = velocity
        try:
            schedule = wait_for(lambda: first_schedule() or self._died(), 30,
                                what=f'a schedule for {velocity:+.5f} m/s')
        except TimeoutError as error:
            raise AssertionError(f'{error} (issued at {issued:.3f} s, now {self.now():.3f} s)\n'
                                 f'{self.history()}') from None
        assert not self._died(), self._died()
        start = schedule.start_time.sec + schedule.start_time.nanosec * 1e-9
        self.wait_until(start + seconds)
        self.check_alone()
        return start, self.now()

    def set_controller(self, name: str, value: bool) -> None:
        service = self.client.node.create_client(SetParameters, '/controller_node/set_parameters')
        assert service.wait_for_service(timeout_sec=10)
        future = service.call_async(SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value))]))
        wait_for(future.done, 10, what=f'set {name}')
        assert future.result().results[0].successful, future.result().results[0].reason

    def boundaries(self, t0: float, t1: float) -> np.ndarray:
        """Period boundaries (s) in [t0, t1] of the schedules running there (one period only)."""
        schedules = [s for s in self.client.messages('/capsubot/schedule') if s.output_enabled]
        starts = [s.start_time.sec + s.start_time.nanosec * 1e-9 for s in schedules]
        running = [(start, s.period) for start, s in zip(starts, schedules, strict=False) if start <= t1]
        last_start, period = running[-1]
        in_window = {round(p, 9) for start, p in running if start > t0} | {round(period, 9)}
        assert len(in_window) == 1, f'the period changed within [{t0}, {t1}]: {in_window}'
        first = last_start + math.ceil((t0 - last_start) / period) * period
        return np.arange(first, t1 + 1e-12, period)

    def positions(self, times: np.ndarray) -> np.ndarray:
        with self.lock:
            samples = np.array(self.states)
        return np.interp(times, samples[:, 0], samples[:, 1])

    def velocity_between(self, t0: float, t1: float) -> float:
        """Average velocity (m/s) over the whole periods within [t0, t1]."""
        edges = self.boundaries(t0, t1)
        x0, x1 = self.positions(edges[[0, -1]])
        return (x1 - x0) / (edges[-1] - edges[0])

    def history(self) -> str:
        """For failures: late schedules, watchdog and NaN counts, the schedules the driver emitted,
        the controller's last statuses and the processes' last output."""
        texts = [process.output() for process in self.processes]
        outputs = ''.join(texts)
        statuses = self.client.messages('/capsubot/controller_status')
        lines = [f'{outputs.count(" late: start time ")} schedule(s) started late; watchdog latched: '
                 f'{"latched off:" in outputs}; measured velocity NaN in '
                 f'{sum(math.isnan(m.measured_velocity) for m in statuses if m.mode == "closed_loop")} '
                 f'closed-loop status(es)']
        lines += [f'schedule {s.sequence} {s.reason}: start '
                  f'{s.start_time.sec + s.start_time.nanosec * 1e-9:.3f} s, period {s.period} s, '
                  f'duty {s.duty:.4f}, on {s.output_enabled}'
                  for s in self.client.messages('/capsubot/schedule')]
        lines += [f'status {m.header.stamp.sec + m.header.stamp.nanosec * 1e-9:.3f} s: commanded '
                  f'{m.commanded_velocity:+.5f}, target {m.target_velocity:+.5f}, measured '
                  f'{m.measured_velocity:+.5f} m/s, period {m.period} s, duty {m.duty:.4f}, '
                  f'{m.amplitude} V: {m.message}'
                  for m in statuses[-15:]]
        for process, text in zip(self.processes, texts, strict=False):
            lines += [f'--- {process.command[0]}', text[-1500:]]
        return '\n'.join(lines)

    def close(self) -> None:
        self.velocity = 0.0
        time.sleep(0.3)
        self._stop.set()
        self._thread.join(timeout=2)
        for process in reversed(self.processes):
            process.stop()


def quiet_domain_client(monkeypatch) -> TestClient:
    """A test client on a ROS domain where no other node runs, set for the nodes started next.

    Other engineers' tests and nodes share this machine; a second simulator on
    the same domain (/clock, /capsubot/state) would make the results garbage.
    """
    for _ in range(20):
        domain = random.randint(1, 232)
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
        client = TestClient('controller_e2e_client')
        time.sleep(1.0)  # discovery on loopback
        if set(client.node.get_node_names()) <= {'controller_e2e_client'}:
            return client
        client.close()
    raise RuntimeError('no quiet ROS domain found in 20 tries')


@pytest.fixture
def suite_factory(tmp_path, monkeypatch):
    suites = []

    def make(map_file, sim_mu):
        suite = Suite(tmp_path, quiet_domain_client(monkeypatch), map_file, sim_mu)
        suites.append(suite)
        suite.wait_ready()
        return suite
    yield make
    for suite in suites:
        suite.close()
        suite.client.close()


def half_speed(map_file) -> float:
    return VelocityChooser(vm.load(map_file)).reachable(+1)[1] / 2


def test_open_loop_reaches_half_speed_both_ways(default_map, suite_factory):
    speed = half_speed(default_map)
    suite = suite_factory(default_map, MU_MAP)
    for velocity in (+speed, -speed):
        start, end = suite.drive(velocity, OPEN_LOOP_RUN)
        achieved = suite.velocity_between(start + SETTLE, end)
        error = achieved / velocity - 1
        print(f'open loop, same model: commanded {velocity:+.5f} m/s, achieved '
              f'{achieved:+.5f} m/s ({100 * error:+.2f} %)')
        assert abs(error) <= 0.05, suite.history()


def closed_loop_reach(suite, velocity, start, end):
    """Simulated seconds after `start` from which every WINDOW average is within 3 %."""
    edges = suite.boundaries(start, end)
    period = edges[1] - edges[0]
    span = max(1, math.ceil(WINDOW / period - 1e-9))
    x = suite.positions(edges)
    averages = (x[span:] - x[:-span]) / (edges[span:] - edges[:-span])
    ends = edges[span:]
    outside = np.flatnonzero(np.abs(averages / velocity - 1) > 0.03)
    if not outside.size:
        reached = ends[0]
    elif outside[-1] == len(ends) - 1:  # the last average is still outside: not reached
        reached = math.inf
    else:
        reached = ends[outside[-1] + 1]
    return reached - start, averages[-1]


@pytest.mark.parametrize('mu_factor', [1.2, 0.8])
def test_closed_loop_corrects_a_friction_20_percent_off(default_map, suite_factory, mu_factor):
    speed = half_speed(default_map)
    sim_mu = MU_MAP * mu_factor
    suite = suite_factory(default_map, sim_mu)
    start, end = suite.drive(+speed, OPEN_LOOP_RUN)
    open_loop = suite.velocity_between(start + SETTLE, end)
    print(f'open loop, simulator mu {sim_mu:.3f} vs map {MU_MAP}: commanded {speed:+.5f} m/s, '
          f'achieved {open_loop:+.5f} m/s ({100 * (open_loop / speed - 1):+.1f} %)')
    suite.set_controller('closed_loop', True)
    for velocity in (+speed, -speed):
        start, end = suite.drive(velocity, CLOSED_LOOP_RUN)
        reach, final = closed_loop_reach(suite, velocity, start, end)
        print(f'closed loop: commanded {velocity:+.5f} m/s, every {WINDOW:.0f} s average within '
              f'3 % from {reach:.1f} s of simulated time on; last {final:+.5f} m/s '
              f'({100 * (final / velocity - 1):+.2f} %)')
        assert reach < 20.0, suite.history()
