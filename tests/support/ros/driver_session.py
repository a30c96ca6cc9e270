"""A driver_node and its test client over DDS, for the driver tests (sim and SCPI backends)."""
from __future__ import annotations

import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from capsubot_common import names
from capsubot_msgs.msg import PwmCommand, SupplyState, VoltageSchedule
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import NodeProcess, wait_for
from support.ros import client as ros_client

# The driver's latched topics, read with a deep history: a state that the next one replaces
# 50 ms later (a rejection the command stream clears) must still reach the test.
OBSERVED = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
SCHEDULE, STATE, PWM = (names.qualify(n) for n in (names.SCHEDULE, names.SUPPLY_STATE, names.PWM))
TIMEOUT = 20.0
LEAD_NS = 4_000_000  # schedule_lead_time the tests run the driver with
SIMULATOR = 'capsubot_sim: simulator'


class Session:
    """A test client subscribed to the driver's outputs, with a PWM publisher (of the driver
    in `namespace`)."""

    def __init__(self, name: str = 'driver_test_client', namespace: str = names.ROOT):
        self.client = ros_client.TestClient(name)
        self.namespace = namespace
        self.schedule_topic, self.state_topic, self.driver = (
            names.qualify(n, namespace) for n in (names.SCHEDULE, names.SUPPLY_STATE, names.DRIVER_NODE))
        self.client.collect(VoltageSchedule, self.schedule_topic, OBSERVED)
        self.client.collect(SupplyState, self.state_topic, OBSERVED)
        self.client.collect(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.pwm = self.client.publisher(PwmCommand, names.qualify(names.PWM, namespace), 10)
        self._feeding: threading.Event | None = None

    def schedules(self) -> list:
        return self.client.messages(self.schedule_topic)

    def states(self) -> list:
        return self.client.messages(self.state_topic)

    def wait_schedule(self, predicate, what: str, timeout: float = TIMEOUT):
        return wait_for(lambda: next((s for s in reversed(self.schedules()) if predicate(s)), None),
                        timeout, what=what)

    def wait_state(self, predicate, what: str, timeout: float = TIMEOUT, since: int | None = None):
        """The first supply state that satisfies `predicate`, from the `since`-th received on
        (`len(states())` taken before the action whose effect may be replaced at once), or by
        default from the latest one received."""
        first = max(0, len(self.states()) - 1) if since is None else since
        return wait_for(lambda: next((s for s in self.states()[first:] if predicate(s)), None),
                        timeout, what=what)

    def send(self, period: float, duty: float, amplitude: float) -> None:
        self.pwm.publish(PwmCommand(period=period, duty=duty, amplitude=amplitude))

    def feed(self, period: float, duty: float, amplitude: float, rate: float = 20.0) -> None:
        """Keep publishing this command (the driver's watchdog needs a stream)."""
        self.stop_feeding()
        done = threading.Event()

        def run():
            while not done.is_set():
                self.send(period, duty, amplitude)
                done.wait(1.0 / rate)
        threading.Thread(target=run, daemon=True).start()
        self._feeding = done

    def stop_feeding(self) -> None:
        if self._feeding is not None:
            self._feeding.set()
            self._feeding = None
            time.sleep(0.1)

    def call(self, srv_type, name: str, request):
        client = self.client.node.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=TIMEOUT), f'{name} not available'
            future = client.call_async(request)
            wait_for(future.done, TIMEOUT, what=f'{name} reply')
            return future.result()
        finally:
            self.client.node.destroy_client(client)

    def transition(self, transition_id: int) -> bool:
        return self.call(ChangeState, self.driver + '/change_state',
                         ChangeState.Request(transition=Transition(id=transition_id))).success

    def lifecycle_state(self) -> str:
        return self.call(GetState, self.driver + '/get_state', GetState.Request()).current_state.label

    def set_double(self, name: str, value: float):
        parameter = Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        return self.call(SetParameters, self.driver + '/set_parameters',
                         SetParameters.Request(parameters=[parameter])).results[0]

    def wait_driving(self, predicate, what: str, timeout: float = 90.0):
        """Wait for `predicate()` while commands are fed, re-arming the driver if a starved
        machine let its command watchdog latch the output off meanwhile (tests that are not
        about the watchdog must not depend on the load)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            latest = self.states()[-1] if self.states() else None
            if latest is not None and latest.state == 'fault' and 'watchdog' in latest.stop_reason:
                self.transition(Transition.TRANSITION_ACTIVATE)
            time.sleep(0.05)
        raise TimeoutError(f'timed out after {timeout:.1f} s waiting for {what}')

    def forget(self) -> None:
        """Drop what was collected so far (each test of a shared driver starts afresh)."""
        with self.client.lock:
            for topic in (self.schedule_topic, self.state_topic):
                self.client.received[topic].clear()

    def ensure_active(self) -> None:
        """Re-arm a driver that latched its output off in an earlier test."""
        if self.lifecycle_state() == 'inactive':
            assert self.transition(Transition.TRANSITION_ACTIVATE)
        assert self.lifecycle_state() == 'active'

    def close(self) -> None:
        self.stop_feeding()
        self.client.close()


def start_driver(log_dir, namespace: str | None = None, **parameters) -> NodeProcess:
    settings = {'command_timeout': 0.5, 'schedule_lead_time': LEAD_NS / 1e9}
    settings.update(parameters)
    return NodeProcess.node('capsubot_driver', 'driver_node', log_dir, parameters=settings,
                            namespace=namespace,
                            log_name=f'driver_node{namespace.replace("/", "_")}' if namespace
                            else None).start()


def start_ns(schedule) -> int:
    return schedule.start_time.sec * 1_000_000_000 + schedule.start_time.nanosec


def stamp_ns(schedule) -> int:
    return schedule.header.stamp.sec * 1_000_000_000 + schedule.header.stamp.nanosec


VISA_TIMEOUT = 0.3  # s: the drivers on the emulator answer fast; a tight I/O timeout


def scpi_parameters(emulator: SupplyEmulator, **extra) -> dict:
    parameters = {'backend': 'scpi', 'resource': emulator.resource, 'visa_timeout': VISA_TIMEOUT,
                  'visa_open_timeout': 0.5, 'reconnect_initial_backoff': 0.1,
                  'reconnect_max_backoff': 0.4, 'max_current': 2.0}
    parameters.update(extra)
    return parameters


def wait_running(emulator: SupplyEmulator, volts: list, dwells: list, what: str,
                 timeout: float = TIMEOUT) -> dict:
    def running():
        state = emulator.state()
        if (state['running'] and state['live'] and state['list_volt'] == volts
                and state['list_dwel'] == pytest.approx(dwells)):
            return state
        return None
    return wait_for(running, timeout, what=what)


def simulator_diagnostics(namespace: str = names.ROOT, **values) -> DiagnosticArray:
    """What the sim_node of `namespace` publishes about the schedules it got (only the keys
    the driver reads; hardware_id: whose status it is)."""
    status = DiagnosticStatus(name=SIMULATOR, hardware_id=names.qualify('sim_node', namespace),
                              values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    return DiagnosticArray(status=[status])
