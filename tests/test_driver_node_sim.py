"""driver_node in its own process over DDS with the sim backend: schedules, the command
watchdog and latching, the lifecycle, run-time parameters (limits only tighten), parameter
files and --help, simulated time. The SCPI backend is in test_driver_node_scpi.py, link
faults against the emulator in test_driver_faults.py."""
import signal
import time

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from capsubot_msgs.msg import PwmCommand
from support.processes import NodeProcess, wait_for
from support.ros.driver_session import (
    LEAD_NS,
    TIMEOUT,
    Session,
    simulator_diagnostics,
    stamp_ns,
    start_driver,
    start_ns,
)

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture(scope='class')
def sim_driver(tmp_path_factory):
    driver = start_driver(tmp_path_factory.mktemp('sim_driver'), backend='sim', autostart=True)
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active')
        yield session, driver
    finally:
        session.close()
        driver.stop()


@pytest.fixture
def sim(sim_driver):
    session, _ = sim_driver
    session.ensure_active()
    time.sleep(0.1)
    session.forget()
    return session


class TestSimBackend:
    """One sim-backend driver shared by these tests (torn down before the next driver starts)."""

    def test_sim_command_publishes_the_quantised_schedule(self, sim):
        sim.feed(0.0604, 0.7, 12.0)
        schedule = sim.wait_schedule(lambda s: s.reason == 'command', 'command schedule')
        sim.stop_feeding()
        sim.send(0.06, 0.7, 0.0)
        assert schedule.output_enabled and schedule.step == pytest.approx(0.001)
        assert list(schedule.voltages) == [12.0] * 42 + [0.0] * 18
        assert (schedule.requested_period, schedule.requested_duty) == (0.0604, 0.7)
        assert schedule.period == pytest.approx(0.06) and schedule.duty == pytest.approx(0.7)
        assert schedule.on_steps == 42 and schedule.amplitude == 12.0
        assert start_ns(schedule) >= stamp_ns(schedule) + LEAD_NS
        sequences = [s.sequence for s in sim.schedules()]
        assert sequences == sorted(sequences) and sequences[0] >= 1

    def test_sim_change_starts_on_a_period_boundary_of_the_running_schedule(self, sim):
        sim.feed(0.06, 0.7, 12.0)
        first = sim.wait_schedule(lambda s: s.reason == 'command' and s.duty == pytest.approx(0.7),
                                  'first schedule')
        time.sleep(0.2)
        sim.feed(0.1, 0.3, 12.0)
        second = sim.wait_schedule(lambda s: s.reason == 'command' and s.duty == pytest.approx(0.3),
                                   'changed schedule')
        sim.stop_feeding()
        sim.send(0.06, 0.7, 0.0)
        assert second.sequence > first.sequence
        assert (start_ns(second) - start_ns(first)) % 60_000_000 == 0
        assert start_ns(second) >= stamp_ns(second) + LEAD_NS

    def test_sim_limits_are_rejected_with_a_reason_and_nothing_changes(self, sim):
        sim.feed(0.06, 0.5, 10.0)
        running = sim.wait_schedule(lambda s: s.reason == 'command' and s.amplitude == 10.0, 'running')
        # Each rejection is replaced within 50 ms by the stream's next accepted command.
        since = len(sim.states())
        sim.send(0.06, 0.5, 25.0)
        state = sim.wait_state(lambda s: 'max_voltage' in s.last_rejection, 'rejection', since=since)
        assert state.last_rejection == 'amplitude 25 V above max_voltage 20 V'
        since = len(sim.states())
        sim.send(0.003, 0.5, 5.0)
        sim.wait_state(lambda s: 'min_period' in s.last_rejection, 'period rejection', since=since)
        since = len(sim.states())
        sim.send(0.06, 0.5, 5e-324)
        sim.wait_state(lambda s: 'smallest non-zero amplitude' in s.last_rejection,
                       'a subnormal amplitude rejected', since=since)
        # The next accepted command clears last_rejection.
        sim.wait_state(lambda s: s.last_rejection == '', 'rejection cleared by the stream',
                       since=since)
        sim.stop_feeding()
        sim.send(0.06, 0.5, 0.0)
        assert all(s.amplitude <= 20.0 and s.amplitude != 5e-324 for s in sim.schedules())
        assert running.sequence in [s.sequence for s in sim.schedules()]

    def test_sim_watchdog_latches_the_output_off_until_activated(self, sim):
        sim.feed(0.06, 0.4, 8.0)
        sim.wait_schedule(lambda s: s.reason == 'command' and s.amplitude == 8.0, 'running')
        sim.stop_feeding()
        stop = sim.wait_schedule(lambda s: s.reason == 'watchdog', 'watchdog stop')
        assert not stop.output_enabled and len(stop.voltages) == 0
        state = sim.wait_state(lambda s: s.state == 'fault', 'latched')
        assert state.stop_reason.startswith('latched: watchdog: no command for 0.50 s (publishing on '
                                            '/capsubot/pwm: /driver_test_client'), state.stop_reason
        assert not state.output_enabled and not state.running
        assert sim.lifecycle_state() == 'inactive'
        # The commander comes back: nothing runs until someone activates the driver.
        sim.feed(0.06, 0.4, 8.0)
        rejected = sim.wait_state(lambda s: 'latched off' in s.last_rejection, 'refused')
        assert 're-arm it with `capsubot driver activate`' in rejected.last_rejection
        time.sleep(0.3)
        assert sim.schedules()[-1].sequence == stop.sequence or not sim.schedules()[-1].output_enabled
        assert sim.transition(Transition.TRANSITION_ACTIVATE)
        sim.wait_schedule(lambda s: s.reason == 'command' and s.sequence > stop.sequence,
                          'running again after activate')
        sim.stop_feeding()
        sim.send(0.06, 0.4, 0.0)

    def test_sim_schedule_the_simulator_rejects_is_not_reported_running_and_latches(self, sim):
        diagnostics = sim.client.publisher(DiagnosticArray, '/diagnostics', 10)
        sim.feed(0.06, 0.4, 15.0)
        schedule = sim.wait_schedule(lambda s: s.reason == 'command' and s.amplitude == 15.0,
                                     'running')
        # /diagnostics is global: another robot's simulator (namespace /b) is not ours.
        before = len(sim.states())
        diagnostics.publish(simulator_diagnostics(
            '/b', last_rejection=f'schedule {schedule.sequence} rejected: above max_voltage',
            pending='', active_sequence=''))
        time.sleep(0.5)
        assert not [s for s in sim.states()[before:] if 'rejected' in s.fault], sim.states()[-1]
        for attempt in range(3):
            since = len(sim.states())
            diagnostics.publish(simulator_diagnostics(
                last_rejection=f'schedule {schedule.sequence} rejected: above max_voltage',
                pending='', active_sequence=''))
            off = sim.wait_schedule(lambda s, q=schedule.sequence: s.reason == 'fault'
                                    and s.sequence > q, 'output off after the rejection')
            state = sim.wait_state(lambda s, q=schedule.sequence: f'rejected schedule {q}'
                                   in s.fault and not s.running, 'fault reported, not running',
                                   since=since)
            assert state.voltage_setpoint == 0.0 and not state.output_enabled
            if attempt < 2:  # retried by the command stream
                schedule = sim.wait_schedule(lambda s, q=off.sequence: s.reason == 'command'
                                             and s.sequence > q, 'retry')
        sim.wait_state(lambda s: s.state == 'fault' and 'in a row' in s.stop_reason, 'latched')
        assert sim.lifecycle_state() == 'inactive'
        sim.stop_feeding()

    def test_sim_invalid_transitions_are_refused_and_the_node_lives_on(self, sim, sim_driver):
        _, driver = sim_driver
        for transition in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_CONFIGURE,
                           Transition.TRANSITION_CLEANUP, Transition.TRANSITION_INACTIVE_SHUTDOWN,
                           Transition.TRANSITION_UNCONFIGURED_SHUTDOWN, 99):
            assert not sim.transition(transition)
        assert driver.returncode is None and sim.lifecycle_state() == 'active'
        assert sim.transition(Transition.TRANSITION_DEACTIVATE)
        assert not sim.transition(Transition.TRANSITION_DEACTIVATE)
        assert driver.returncode is None and sim.lifecycle_state() == 'inactive'


def test_sim_runtime_parameters_only_tighten(tmp_path):
    driver = start_driver(tmp_path, backend='sim', autostart=True)
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active')
        session.feed(0.06, 0.4, 15.0)
        session.wait_schedule(lambda s: s.reason == 'command' and s.amplitude == 15.0, 'running')
        result = session.set_double('min_period', 5.0)  # above max_period 1 s
        assert not result.successful and 'max_period' in result.reason
        result = session.set_double('step', 0.002)  # instrument grid: read-only at run time
        assert not result.successful and 'read-only' in result.reason
        for name, value, field in (('max_voltage', 100.0, 'max_voltage 100 V is above the current'),
                                   ('max_period', 2.0, 'max_period 2 s is above'),
                                   ('min_period', 0.001, 'min_period 0.001 s is below'),
                                   ('max_current', 3.0, 'max_current 3 A is above'),
                                   ('command_timeout', 0.9, 'can only be shortened'),
                                   ('command_timeout', 0.0, 'out of range')):
            result = session.set_double(name, value)
            assert not result.successful and field in result.reason, (name, result.reason)
        result = session.set_double('instrument_watchdog_delay', 0.0)
        assert not result.successful and 'read-only' in result.reason
        assert session.set_double('max_voltage', 12.0).successful
        stop = session.wait_schedule(lambda s: s.reason == 'limits', 'limits stop')
        assert not stop.output_enabled
        session.wait_state(lambda s: 'max_voltage 12 V' in s.last_rejection, 'commands now rejected')
        assert not session.set_double('max_voltage', 20.0).successful  # no way back at run time
        session.feed(0.06, 0.4, 9.0)
        session.wait_schedule(lambda s: s.reason == 'command' and s.amplitude == 9.0, 'running again')
        assert session.set_double('command_timeout', 0.3).successful
        session.stop_feeding()
        state = session.wait_state(lambda s: s.state == 'fault', 'latched by the shorter watchdog')
        assert state.stop_reason.startswith('latched: watchdog: no command for 0.30 s (')
        assert driver.stop(signal.SIGINT) == 0
    finally:
        session.close()
        driver.stop()


def test_sim_shutdown_leaves_the_node_finalized_and_running(tmp_path):
    driver = start_driver(tmp_path, backend='sim', autostart=True)
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active')
        session.feed(0.06, 0.4, 8.0)
        session.wait_schedule(lambda s: s.reason == 'command', 'running')
        assert session.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert session.wait_schedule(lambda s: s.reason == 'shutdown', 'off schedule')
        time.sleep(0.5)
        assert driver.returncode is None and session.lifecycle_state() == 'finalized'
        state = session.wait_state(lambda s: 'finalized' in s.last_rejection, 'commands refused')
        assert state.state == 'finalized' and not state.output_enabled
        assert not session.transition(Transition.TRANSITION_CONFIGURE)
        assert driver.stop(signal.SIGINT) == 0
        assert 'Traceback' not in driver.output()
    finally:
        session.close()
        driver.stop()


def test_unconfigured_driver_logs_and_reports_ignored_commands(tmp_path):
    driver = start_driver(tmp_path, backend='sim')
    session = Session()
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        message = PwmCommand(period=0.06, duty=0.5, amplitude=5.0)
        message.header.stamp = Time(sec=123, nanosec=456)
        session.pwm.publish(message)
        state = session.wait_state(lambda s: s.last_command_stamp.sec == 123, 'the command echoed')
        assert 'unconfigured, not active' in state.last_rejection
        wait_for(lambda: 'command rejected: driver_node is unconfigured' in driver.output(), TIMEOUT,
                 what='a warning in the log')
    finally:
        session.close()
        driver.stop()


@pytest.mark.parametrize('content, message', [
    ('driver_node:\n  ros__parameters:\n    max_volts: 5.0\n',
     'unknown parameter(s) for /driver_node: max_volts (did you mean max_voltage?)'),
    ('driver:\n  ros__parameters:\n    max_voltage: 5.0\n',
     'has no section for node /driver_node (its sections: driver)'),
])
def test_a_typo_in_the_parameter_file_is_refused(tmp_path, content, message):
    params = tmp_path / 'typo.yaml'
    params.write_text(content)
    driver = NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, params_file=params)
    with driver:
        assert driver.wait(timeout=TIMEOUT) == 2
    assert message in driver.output()


def test_help_prints_usage_and_starts_no_node(tmp_path):
    driver = NodeProcess.node('capsubot_driver', 'driver_node', tmp_path, extra_args=['--help'])
    with driver:
        assert driver.wait(timeout=TIMEOUT) == 0
    text = driver.output()
    assert text.startswith('usage: driver_node') and 'instrument_watchdog_delay (1.0)' in text
    assert 'configured' not in text


def test_sim_time_schedules_follow_clock_and_sigint_turns_the_output_off(tmp_path):
    driver = start_driver(tmp_path, backend='sim', autostart=True, use_sim_time=True)
    session = Session()
    clock = session.client.publisher(Clock, '/clock', CLOCK_QOS)
    try:
        session.client.wait_for_subscribers(session.pwm, timeout=TIMEOUT)
        session.wait_state(lambda s: s.state == 'active', 'driver active')
        session.send(0.06, 0.7, 12.0)
        session.wait_state(lambda s: '/clock' in s.last_rejection, 'rejected before /clock')
        sim_now = [1000 * 1_000_000_000]

        def tick(seconds: float):
            sim_now[0] += round(seconds * 1e9)
            clock.publish(Clock(clock=Time(sec=sim_now[0] // 10**9, nanosec=sim_now[0] % 10**9)))

        def commanded():
            tick(0.0)
            session.send(0.06, 0.7, 12.0)
            time.sleep(0.05)
            return next((s for s in session.schedules() if s.reason == 'command'), None)
        schedule = wait_for(commanded, TIMEOUT, what='schedule in simulated time')
        assert 1000 * 10**9 <= start_ns(schedule) <= sim_now[0] + LEAD_NS
        assert start_ns(schedule) - stamp_ns(schedule) == LEAD_NS
        # Wall time passes, simulated time does not: no watchdog.
        time.sleep(1.0)
        assert not any(s.reason == 'watchdog' for s in session.schedules())
        for _ in range(10):
            tick(0.1)
            time.sleep(0.05)
        session.wait_schedule(lambda s: s.reason == 'watchdog', 'watchdog in simulated time')
        session.wait_state(lambda s: s.state == 'fault', 'latched in simulated time')
        assert session.transition(Transition.TRANSITION_ACTIVATE)
        session.send(0.06, 0.7, 12.0)
        session.wait_schedule(lambda s: s.reason == 'command' and s.sequence > schedule.sequence,
                              'running again')
        assert driver.stop(signal.SIGINT) == 0
        session.wait_schedule(lambda s: s.reason == 'shutdown', 'shutdown schedule')
        assert not session.schedules()[-1].output_enabled
    finally:
        session.close()
        driver.stop()
