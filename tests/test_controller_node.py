"""controller_node in its own process over DDS (wall clock, no simulator or driver):
/cmd_vel in, PwmCommand and ControllerStatus out, parameters, map reload, shutdown."""
import math
import signal
import threading
import time

import pytest
from geometry_msgs.msg import Twist
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_srvs.srv import Trigger

from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import VelocityChooser
from capsubot_msgs.msg import ControllerStatus, PwmCommand
from capsubot_sim.model import ModelParams
from support.processes import NodeProcess, wait_for

PWM, STATUS = '/capsubot/pwm', '/capsubot/controller_status'
SMALL_GRID = vm.MapGrid(period_min=0.118, period_max=0.132, step=0.001)
OTHER_GRID = vm.MapGrid(period_min=0.050, period_max=0.056, step=0.001)


@pytest.fixture(scope='module')
def maps(tmp_path_factory):
    """Small real maps (the node's parameters are the defaults: Table 1, 12 V)."""
    folder = tmp_path_factory.mktemp('maps')
    small = vm.build(grid=SMALL_GRID).save(folder / 'small.npz')
    other = vm.build(grid=OTHER_GRID).save(folder / 'other.npz')
    wrong = vm.build(ModelParams(mu=0.3), OTHER_GRID).save(folder / 'mu03.npz')
    garbage = folder / 'garbage.npz'
    garbage.write_bytes(b'not a map')
    return {'small': small, 'other': other, 'wrong': wrong, 'garbage': garbage}


class Driving:
    """Publishes /cmd_vel at 20 Hz from a thread while `velocity` is not None."""

    def __init__(self, client):
        self.publisher = client.publisher(Twist, '/cmd_vel', 10)
        self.velocity = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            if self.velocity is not None:
                message = Twist()
                message.linear.x = float(self.velocity)
                self.publisher.publish(message)
            time.sleep(0.05)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)


def start_controller(tmp_path, **parameters):
    node = NodeProcess.node('capsubot_controller', 'controller_node', tmp_path,
                            parameters={'command_timeout': 0.5, **parameters},
                            env={'CAPSUBOT_CACHE_DIR': str(tmp_path / 'cache')})
    node.start()
    return node


def wait_message(client, topic, predicate, what, since=0, timeout=20.0):
    """The newest message on `topic` after the first `since` ones that satisfies `predicate`."""
    def found():
        return next((m for m in reversed(client.messages(topic)[since:]) if predicate(m)), None)
    return wait_for(found, timeout, what=what)


def mark(client):
    """How many PWM commands and statuses arrived so far (for `since`)."""
    return len(client.messages(PWM)), len(client.messages(STATUS))


def wait_pwm(client, predicate, what, since=(0, 0), timeout=20.0):
    return wait_message(client, PWM, predicate, what, since[0], timeout)


def wait_status(client, predicate, what, since=(0, 0), timeout=20.0):
    return wait_message(client, STATUS, predicate, what, since[1], timeout)


def assert_stopped_last(client, count):
    """The controller, stopped after `count` PWM commands had arrived, sent amplitude 0 last.

    It exits once this reader acknowledged the stop; the client's executor may still be
    taking the last messages, so the stop is waited for first."""
    wait_for(lambda: any(m.amplitude == 0.0 for m in client.messages(PWM)[count:]), 5,
             what='stop on shutdown')
    final = client.messages(PWM)[count:]
    assert final[-1].amplitude == 0.0, [m.amplitude for m in final]


def set_parameter(client, name, value):
    """Set one parameter of controller_node; returns the SetParametersResult."""
    service = client.node.create_client(SetParameters, '/controller_node/set_parameters')
    assert service.wait_for_service(timeout_sec=10)
    if isinstance(value, str):
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    elif isinstance(value, bool):
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    else:
        parameter_value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    future = service.call_async(SetParameters.Request(
        parameters=[Parameter(name=name, value=parameter_value)]))
    wait_for(future.done, 10, what=f'set {name}')
    return future.result().results[0]


def test_default_map_commands_status_saturation_rejection_timeout(tmp_path, ros_client):
    ros_client.collect(PwmCommand, PWM)
    ros_client.collect(ControllerStatus, STATUS)
    node = start_controller(tmp_path)
    driving = Driving(ros_client)
    try:
        wait_status(ros_client, lambda s: s.message == 'waiting for /cmd_vel', 'first status',
                    timeout=60)
        assert 'building the velocity map' in node.output()
        cached = list((tmp_path / 'cache' / 'maps').glob('*.npz'))
        assert len(cached) == 1
        chooser = VelocityChooser(vm.load(cached[0], expected_params=ModelParams()))
        expected = chooser.choose(0.01)

        since = mark(ros_client)
        driving.velocity = 0.01
        command = wait_pwm(ros_client, lambda m: m.amplitude > 0, 'a PWM command', since)
        assert (command.period, command.duty, command.amplitude) == \
            pytest.approx((expected.period, expected.duty, 12.0))
        status = wait_status(ros_client, lambda s: s.commanded_velocity == 0.01, 'status', since)
        assert status.predicted_velocity == pytest.approx(expected.predicted_velocity)
        assert (status.mode, status.policy, status.stopped, status.saturated) == \
            ('open_loop', 'nearest', False, False)
        assert math.isnan(status.measured_velocity)  # no tracking
        count = len(ros_client.messages(PWM))
        # Re-published while driving (the driver's watchdog needs it), unchanged.
        wait_for(lambda: len(ros_client.messages(PWM)) >= count + 10, 20.0,
                 what='the command re-published')
        assert {(m.period, m.duty, m.amplitude) for m in ros_client.messages(PWM)[count:]} == \
            {(command.period, command.duty, command.amplitude)}

        since = mark(ros_client)
        driving.velocity = 0.5  # far beyond the fastest point
        status = wait_status(ros_client, lambda s: s.saturated, 'saturated status', since)
        # The fastest point or a cheaper one within the tolerance (1e-4 m/s) of it.
        assert abs(status.predicted_velocity - chooser.reachable(+1)[1]) <= 1e-4
        time.sleep(1.0)
        assert node.output().count('beyond the fastest forward point') == 1  # warned once

        since = mark(ros_client)
        driving.velocity = math.nan
        stop = wait_pwm(ros_client, lambda m: m.amplitude == 0.0, 'stop command', since)
        assert stop.period > 0 and 0 < stop.duty < 1
        status = wait_status(ros_client, lambda s: s.stopped, 'stopped status', since)
        assert 'rejected' in status.message and 'finite' in status.message

        since = mark(ros_client)
        driving.velocity = -0.01
        wait_pwm(ros_client, lambda m: m.amplitude > 0, 'driving again', since)
        since = mark(ros_client)
        driving.velocity = None
        wait_pwm(ros_client, lambda m: m.amplitude == 0.0, 'stop after command_timeout', since)
        status = wait_status(ros_client, lambda s: s.stopped, 'timeout status', since)
        assert 'no /cmd_vel for 0.50 s' in status.message
    finally:
        driving.close()
        assert node.stop(signal.SIGINT) == 0, node.output()[-2000:]
    again = start_controller(tmp_path)
    try:
        wait_for(lambda: 'default map' in again.output(), 30, what='cached map loaded')
        assert 'building the velocity map' not in again.output()
    finally:
        again.stop()


def test_parameters_reload_and_stop_on_shutdown(tmp_path, ros_client, maps):
    ros_client.collect(PwmCommand, PWM)
    ros_client.collect(ControllerStatus, STATUS)
    node = start_controller(tmp_path, map_file=str(maps['small']), command_timeout=0.0)
    driving = Driving(ros_client)
    try:
        small = vm.load(maps['small'])
        driving.velocity = 0.01
        nearest = VelocityChooser(small).choose(0.01)
        wait_pwm(ros_client, lambda m: m.amplitude > 0 and m.duty == pytest.approx(nearest.duty)
                 and m.period == pytest.approx(nearest.period), 'nearest choice', timeout=30)

        since = mark(ros_client)
        assert set_parameter(ros_client, 'policy', 'fixed_period').successful
        fixed = VelocityChooser(small, 'fixed_period')
        wait_pwm(ros_client, lambda m: m.period == pytest.approx(fixed.fixed_period),
                 'fixed period', since)
        wait_status(ros_client, lambda s: s.policy == 'fixed_period', 'policy in status', since)

        result = set_parameter(ros_client, 'policy', 'fastest')
        assert not result.successful and 'must be one of nearest, fixed_period' in result.reason
        result = set_parameter(ros_client, 'map_file', str(maps['garbage']))
        assert not result.successful and 'not a velocity map file' in result.reason
        result = set_parameter(ros_client, 'map_file', str(maps['wrong']))
        assert not result.successful and 'mu: file 0.3, expected 0.29' in result.reason
        result = set_parameter(ros_client, 'hysteresis', -1.0)
        assert not result.successful
        result = set_parameter(ros_client, 'amplitude', 6.0)
        assert not result.successful and 'read-only' in result.reason

        since = mark(ros_client)
        assert set_parameter(ros_client, 'map_file', str(maps['other'])).successful
        other = VelocityChooser(vm.load(maps['other']), 'fixed_period')
        wait_pwm(ros_client, lambda m: m.period == pytest.approx(other.fixed_period),
                 'period of the other map', since)

        service = ros_client.node.create_client(Trigger, '/controller_node/reload_map')
        assert service.wait_for_service(timeout_sec=10)
        future = service.call_async(Trigger.Request())
        wait_for(future.done, 10, what='reload_map')
        assert future.result().success and 'map reloaded' in future.result().message

        since = mark(ros_client)
        assert set_parameter(ros_client, 'closed_loop', True).successful
        status = wait_status(ros_client, lambda s: s.mode == 'closed_loop', 'closed loop mode',
                             since)
        assert status.period == pytest.approx(other.fixed_period)  # the flank at T*
        assert not status.stopped
    finally:
        driving.close()
        count = len(ros_client.messages(PWM))
        assert node.stop(signal.SIGINT) == 0, node.output()[-2000:]
    assert_stopped_last(ros_client, count)


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_while_driving_sends_the_stop_and_exits_cleanly(tmp_path, ros_client, maps,
                                                                      signum):
    """SIGTERM (a supervisor) and SIGHUP (the terminal of `ros2 run` closed) stop the output
    as Ctrl-C does: the last command is amplitude 0, and the controller exits 0."""
    ros_client.collect(PwmCommand, PWM)
    node = start_controller(tmp_path, map_file=str(maps['small']), command_timeout=0.0)
    driving = Driving(ros_client)
    try:
        driving.velocity = 0.01
        wait_pwm(ros_client, lambda m: m.amplitude > 0, 'driving', timeout=30)
    finally:
        driving.close()
        count = len(ros_client.messages(PWM))
        assert node.stop(signum) == 0, node.output()[-2000:]
    assert_stopped_last(ros_client, count)


def test_an_identified_model_file_and_a_measured_map(tmp_path, ros_client, maps):
    """model_file sets model.*: a map of that model is taken, one of Table 1 refused; a measured map has
    no model to check and is driven by its interpolated velocities."""
    from capsubot_calibration.measured_map import build_measured
    from capsubot_calibration.points import MeasuredPoints
    from capsubot_sim.model import save_model_file, steady_state_grid

    identified = ModelParams(mu=0.27, coil_time_constant=0.002, force_gradient=20.0)
    model_file = save_model_file(tmp_path / 'robot.yaml', identified)
    own = vm.build(identified, OTHER_GRID).save(tmp_path / 'own.npz')
    duties = [0.1 * k for k in range(1, 10)]
    truth = steady_state_grid(identified, [0.053] * 9, duties, amplitude=12.0)
    points = MeasuredPoints([0.053] * 9, duties, [12.0] * 9, truth.velocity, [float('nan')] * 9,
                            tuple(f'row {k}' for k in range(9)))
    measured = build_measured(points, OTHER_GRID, sources=['bench.csv']).save(tmp_path / 'measured.npz')
    ros_client.collect(PwmCommand, PWM)
    node = start_controller(tmp_path, model_file=str(model_file), map_file=str(own), command_timeout=0.0)
    driving = Driving(ros_client)
    try:
        wait_for(lambda: 'map ' in node.output() and 'points, built' in node.output(), 30,
                 what='the identified model map loaded')
        assert f'model from {model_file}' in node.output()
        result = set_parameter(ros_client, 'map_file', str(maps['other']))  # Table 1, same grid
        assert not result.successful and 'coil_time_constant: file 0.0, expected 0.002' in result.reason
        assert set_parameter(ros_client, 'map_file', str(measured)).successful
        wait_for(lambda: 'measured (9 points from bench.csv' in node.output(), 10, what='measured map log')
        expected = VelocityChooser(vm.load(measured)).choose(0.004)
        assert expected.period == pytest.approx(0.053) and expected.predicted_velocity > 0
        since = mark(ros_client)
        driving.velocity = 0.004
        wait_pwm(ros_client, lambda m: m.amplitude > 0 and m.period == pytest.approx(expected.period)
                 and m.duty == pytest.approx(expected.duty), 'a point of the measured map', since)
    finally:
        driving.close()
        assert node.stop(signal.SIGINT) == 0, node.output()[-2000:]


def test_a_bad_model_file_stops_the_controller_naming_the_field(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('model:\n  force_exponent: 0\n')
    node = start_controller(tmp_path, model_file=str(bad))
    assert node.wait(timeout=60) == 2
    assert 'model.force_exponent must be finite and > 0' in node.output()
