"""Helpers of the sim_node process tests (no tests here): start the node, talk to it over DDS."""
from __future__ import annotations

import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from capsubot_msgs.msg import VoltageSchedule
from support.processes import NodeProcess, wait_for

NS = 1_000_000_000
MS = 1_000_000
SCHEDULE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def best_effort(depth: int) -> QoSProfile:
    """A sensor-data subscription deep enough to keep a whole run."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def start_sim(log_dir, **parameters) -> NodeProcess:
    return NodeProcess.node('capsubot_sim', 'sim_node', log_dir, parameters=parameters).start()


def pwm(period_steps: int, on_steps: int, volts: float = 12.0) -> list[float]:
    """One period on the 1 ms grid: on_steps samples at volts, then zeros."""
    return [volts] * on_steps + [0.0] * (period_steps - on_steps)


def schedule_msg(voltages, start_ns: int = 0, sequence: int = 1, step: float = 0.001,
                 output_enabled: bool = True) -> VoltageSchedule:
    msg = VoltageSchedule()
    msg.sequence = sequence
    msg.start_time = Time(sec=start_ns // NS, nanosec=start_ns % NS)
    msg.step = step
    msg.voltages = [float(v) for v in voltages]
    msg.output_enabled = output_enabled
    msg.period = len(voltages) * step
    msg.on_steps = sum(1 for v in voltages if v > 0)
    msg.duty = msg.on_steps / len(voltages) if len(voltages) else 0.0
    msg.amplitude = max(voltages, default=0.0)
    msg.reason = 'command'
    return msg


class SimLink:
    """The test client's side of a running sim_node: schedules, diagnostics, services."""

    def __init__(self, client, node_name: str = 'sim_node'):
        self.client = client
        self.node_name = node_name
        self.schedules = client.publisher(VoltageSchedule, '/capsubot/schedule', SCHEDULE_QOS)
        client.collect(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)

    def diagnostics(self) -> dict[str, str]:
        """Key/values of the latest simulator status (empty before the first)."""
        for array in reversed(self.client.messages('/diagnostics')):
            for status in array.status:
                if status.name == 'capsubot_sim: simulator':
                    values = {kv.key: kv.value for kv in status.values}
                    values['level'] = int.from_bytes(status.level, 'little') \
                        if isinstance(status.level, bytes) else int(status.level)
                    values['message'] = status.message
                    return values
        return {}

    def wait_diagnostics(self, predicate, timeout: float = 20.0, what: str = 'diagnostics'):
        return wait_for(lambda: (lambda d: d if d and predicate(d) else None)(self.diagnostics()),
                        timeout, what=what)

    def send(self, msg: VoltageSchedule, timeout: float = 20.0) -> None:
        """Publish once the simulator subscribes (so every schedule is delivered)."""
        self.client.wait_for_subscribers(self.schedules, timeout=timeout)
        self.schedules.publish(msg)

    def call(self, srv_type, name: str, request, timeout: float = 20.0):
        service = self.client.node.create_client(srv_type, f'/{self.node_name}/{name}')
        try:
            if not service.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f'service {name} not available')
            future = service.call_async(request)
            wait_for(future.done, timeout, what=f'{name} response')
            return future.result()
        finally:
            self.client.node.destroy_client(service)

    def set_parameters(self, **values):
        request = SetParameters.Request(parameters=[
            Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
        assert all(isinstance(p, ParameterMsg) for p in request.parameters)
        return self.call(SetParameters, 'set_parameters', request).results

    def wait_sim_time(self, seconds: float, timeout: float = 60.0) -> dict[str, str]:
        return self.wait_diagnostics(lambda d: float(d['sim_time']) >= seconds - 1e-9, timeout,
                                     what=f'simulated time {seconds} s')


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def check_sampling(stamps, expected, minimum_fraction: float = 0.8) -> None:
    """Stamps are instants of the expected grid, in order, none repeated, and most of them arrived.

    Best-effort delivery may drop messages when the machine is saturated, so
    the tests check what arrived and that enough did; the count goes to the log.
    """
    stamps = np.asarray(stamps, dtype=np.int64)
    expected = np.asarray(expected, dtype=np.int64)
    print(f'received {len(stamps)} of {len(expected)} samples')
    assert np.all(np.diff(stamps) > 0), 'samples out of order or repeated'
    assert np.all(np.isin(stamps, expected)), 'samples off the grid'
    assert len(stamps) >= minimum_fraction * len(expected), f'only {len(stamps)} of {len(expected)} arrived'


def frame_times(end_s: float, rate: float = 240.0) -> np.ndarray:
    """The camera grid floor(k * 1e9 / rate) ns up to end_s."""
    return np.array([k * NS // int(rate) for k in range(int(end_s * rate) + 1)], dtype=np.int64)


def receive_all(client, topic: str, expected: int, timeout: float = 30.0) -> list:
    """The messages on topic once `expected` arrived (a loaded machine may still be
    delivering a backlog) or the timeout passed; the caller asserts the count."""
    try:
        wait_for(lambda: len(client.received[topic]) >= expected, timeout, what=f'{expected} on {topic}')
    except TimeoutError:
        pass
    time.sleep(0.1)  # anything beyond the expected count shows too
    return client.messages(topic)
