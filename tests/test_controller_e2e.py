"""End to end in lockstep simulated time, every node in its own process (issue 5, 21):
sim_node (publish_clock, pacing lockstep) -> driver_node (sim backend) -> controller_node,
/cmd_vel from the test, which takes part in the lockstep (support/ros/lockstep.py): the
commands go out at exact instants of simulated time and the clock waits for every node and
for the test, so no wall-clock margin or CPU load decides the result. The velocity is
measured here, independently of the controller, from the simulator's /capsubot/state (exact
housing position x) over whole PWM periods of the schedule the driver published.
"""
import math
import random
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from capsubot_bringup.plan import LOCKSTEP_DRIVER_COMMAND_TIMEOUT, LOCKSTEP_SCHEDULE_LEAD
from capsubot_common import topics
from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import VelocityChooser
from capsubot_msgs.msg import CapsuleState, ControllerStatus, VoltageSchedule
from support.processes import NodeProcess, wait_for
from support.ros.client import TestClient
from support.ros.lockstep import LockstepPeer

pytestmark = pytest.mark.e2e

OPEN_LOOP_RUN = 6.0    # s of simulated time per open-loop command
SETTLE = 2.0           # s excluded at the start of an open-loop run
CLOSED_LOOP_RUN = 16.0  # s of simulated time observed per closed-loop command
# s: each closed-loop command must be reached (every WINDOW average within 3 %) this soon. In
# lockstep the run is the same on every machine; measured 4.0-7.0 s (docs/controller.md).
CLOSED_LOOP_REACH = 12.0
# s: the closed-loop velocity is averaged over the whole PWM periods spanning this (32 at the
# fastest period, ~45 mm of travel at half speed). The controller alternates two neighbouring
# duties period by period, so shorter averages see that pattern.
WINDOW = 4.0
MU_MAP = 0.29
WALL_TIMEOUT = 300.0   # s: a hung node is reported as a timeout, never a result
STATE, SCHEDULE, STATUS = '/capsubot/state', '/capsubot/schedule', '/capsubot/controller_status'


@pytest.fixture(scope='module')
def default_map(tmp_path_factory):
    """The default map (20..200 ms on 1 ms, Table 1, 12 V), built into the test's folder."""
    path = tmp_path_factory.mktemp('map') / 'default.npz'
    return vm.build(jobs=2).save(path)


def stamp(message) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def start_time(schedule) -> float:
    return schedule.start_time.sec + schedule.start_time.nanosec * 1e-9


class Suite:
    """The three nodes and the test, in lockstep."""

    def __init__(self, tmp_path, client, map_file, sim_mu):
        self.client = client
        self.peer = LockstepPeer(client, inputs={STATE: (CapsuleState, topics.SAMPLES),
                                                 SCHEDULE: (VoltageSchedule, topics.SCHEDULE_QUEUE)},
                                 collected={STATUS: (ControllerStatus, topics.COMMANDS)})
        self.processes = [
            NodeProcess.node('capsubot_sim', 'sim_node', tmp_path, parameters={
                'publish_clock': True, 'real_time_factor': 0.0, 'pacing': 'lockstep',
                'lockstep_participants': ['/controller_node', '/driver_node', self.peer.name],
                'model.mu': sim_mu, 'state_rate': 200.0}),
            NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, parameters={
                'backend': 'sim', 'autostart': True, 'use_sim_time': True,
                'command_timeout': LOCKSTEP_DRIVER_COMMAND_TIMEOUT,
                'schedule_lead_time': LOCKSTEP_SCHEDULE_LEAD}),
            NodeProcess.node('capsubot_controller', 'controller_node', tmp_path, parameters={
                'use_sim_time': True, 'map_file': str(map_file), 'command_timeout': 0.0}),
        ]
        for process in self.processes:
            process.start()

    def messages(self, topic: str) -> list:
        with self.peer.lock:
            return list(self.peer.messages[topic])

    def _died(self) -> str:
        return next((f'{p.command[0]} exited:\n{p.output()[-2000:]}' for p in self.processes
                     if p.returncode is not None), '')

    def wait_ready(self) -> None:
        """Until the clock runs, the test is its participant and the controller hears it."""
        wait_for(lambda: (self.peer.now() >= 0 and self.client.node.count_subscribers('/cmd_vel'))
                 or self._died(), 60, what='simulator, driver and controller')
        assert not self._died(), self._died()
        self.check_alone()

    def check_alone(self) -> None:
        """Only this suite's simulator publishes /clock and states on the domain."""
        for topic in ('/clock', STATE):
            count = self.client.node.count_publishers(topic)
            assert count == 1, f'{count} publishers on {topic}: another suite shares the domain'
        times = [stamp(m) for m in self.messages(STATE)]
        assert all(b > a for a, b in zip(times, times[1:], strict=False)), 'simulated time went back'

    def wait_until(self, sim_time: float) -> None:
        try:
            self.peer.wait_until(sim_time, WALL_TIMEOUT)
        except TimeoutError as error:
            raise AssertionError(f'{error}\n{self.history()}') from None
        assert not self._died(), self._died()

    def drive(self, velocity: float, seconds: float) -> tuple[float, float]:
        """Command `velocity` at the next free instant, until `seconds` of simulated time after
        the schedule it causes starts; (start of that schedule, end) in s."""
        self.check_alone()
        issued = self.peer.command(velocity)
        self.wait_until(issued + 2.0)
        schedule = next((s for s in self.messages(SCHEDULE)
                         if s.output_enabled and stamp(s) >= issued), None)
        assert schedule is not None, (f'no schedule for {velocity:+.5f} m/s within 2 s of '
                                      f'simulated time (issued at {issued:.3f} s)\n{self.history()}')
        start = start_time(schedule)
        self.wait_until(start + seconds)
        self.check_alone()
        return start, self.peer.now()

    def set_controller(self, name: str, value: bool) -> None:
        """Set a controller parameter at an instant of simulated time: the test holds the
        clock there while it calls the service, so the change takes effect there."""
        self.peer.hold(self.peer.now() + 0.5)
        self.peer.held(WALL_TIMEOUT)
        service = self.client.node.create_client(SetParameters, '/controller_node/set_parameters')
        assert service.wait_for_service(timeout_sec=10)
        future = service.call_async(SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value))]))
        wait_for(future.done, 10, what=f'set {name}')
        self.peer.release()
        assert future.result().results[0].successful, future.result().results[0].reason

    def boundaries(self, t0: float, t1: float) -> np.ndarray:
        """Period boundaries (s) in [t0, t1] of the schedules running there (one period only)."""
        schedules = [s for s in self.messages(SCHEDULE) if s.output_enabled]
        running = [(start_time(s), s.period) for s in schedules if start_time(s) <= t1]
        last_start, period = running[-1]
        in_window = {round(p, 9) for start, p in running if start > t0} | {round(period, 9)}
        assert len(in_window) == 1, f'the period changed within [{t0}, {t1}]: {in_window}'
        first = last_start + math.ceil((t0 - last_start) / period) * period
        return np.arange(first, t1 + 1e-12, period)

    def positions(self, times: np.ndarray) -> np.ndarray:
        samples = np.array([(stamp(m), m.x) for m in self.messages(STATE)])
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
        statuses = self.messages(STATUS)
        lines = [f'{outputs.count(" late: start time ")} schedule(s) started late; watchdog latched: '
                 f'{"latched off:" in outputs}; measured velocity NaN in '
                 f'{sum(math.isnan(m.measured_velocity) for m in statuses if m.mode == "closed_loop")} '
                 f'closed-loop status(es)']
        lines += [f'schedule {s.sequence} {s.reason}: start {start_time(s):.3f} s, period '
                  f'{s.period} s, duty {s.duty:.4f}, on {s.output_enabled}'
                  for s in self.messages(SCHEDULE)]
        lines += [f'status {stamp(m):.3f} s: commanded {m.commanded_velocity:+.5f}, target '
                  f'{m.target_velocity:+.5f}, measured {m.measured_velocity:+.5f} m/s '
                  f'(+-{m.measured_velocity_uncertainty:.5f} {m.measurement_problem}), '
                  f'period {m.period} s, duty {m.duty:.4f}, {m.amplitude} V: {m.message}'
                  for m in statuses[-15:]]
        for process, text in zip(self.processes, texts, strict=False):
            lines += [f'--- {process.command[0]}', text[-1500:]]
        return '\n'.join(lines)

    def close(self) -> None:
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
        assert reach < CLOSED_LOOP_REACH, suite.history()
