"""ScpiBackend's worker against a fake instrument: timed changes, stops, faults, reconnection."""
import time

import pytest
from scpi_fakes import FakeProfile, FakeTransport, make_backend, wait_until

from capsubot_driver.backends import ScpiBackend, SimBackend
from capsubot_driver.backends.scpi import WATCHDOG_QUIET_MARGIN_S
from capsubot_driver.core import DriverCore, Limits
from capsubot_driver.scpi.instrument_profiles import InstrumentError, SupplySetup
from capsubot_driver.scpi.transport import ConnectionFault


def test_a_change_is_loaded_in_the_old_off_time_and_triggered_on_the_boundary():
    backend, profile, _ = make_backend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        first = core.command(0.06, 0.5, 10.0, time.time_ns())
        backend.apply(first)
        wait_until(lambda: profile.actions().count('trigger') == 1)
        second = core.command(0.1, 0.3, 10.0, time.time_ns() + 1_000_000)
        backend.apply(second)
        wait_until(lambda: profile.actions().count('trigger') == 2)
        loads = [t for t, action, _ in profile.log if action == 'load']
        triggers = [t for t, action, _ in profile.log if action == 'trigger']
        load_time, trigger_time = loads[1], triggers[1]
        boundary = second.start_ns
        assert (boundary - first.start_ns) % first.pwm.period_ns == 0
        assert triggers[0] >= first.start_ns
        # The old list is in its off-time from boundary - 30 ms: the new one loads after that.
        assert load_time >= boundary - first.pwm.off_time * 1e9
        assert trigger_time >= boundary
        # The fake logs the trigger as it is sent; the worker records it once answered.
        wait_until(lambda: backend.status().applied_sequence == second.sequence)
        assert backend.status().running
    finally:
        assert backend.close(2.0)
    assert profile.actions()[-2:] == ['stop', 'disarm_watchdog']  # off, then the watchdog is idle


def test_on_a_shared_instrument_a_finite_list_is_re_armed_on_its_boundaries_while_the_driver_lives():
    backend, profile, _ = make_backend(watchdog_delay=1.0, shared_instrument=True)
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        event = core.command(0.1, 0.3, 10.0, time.time_ns())
        backend.apply(event)
        wait_until(lambda: profile.actions().count('trigger') >= 3, timeout=5.0)
        loads = [(t, detail) for t, action, detail in profile.log if action == 'load']
        triggers = [t for t, action, _ in profile.log if action == 'trigger']
        assert all(pwm == event.pwm and count == 10 for _, (pwm, count) in loads)  # 10 x 0.1 s
        # Re-armed half-way (5 periods), on the period grid of the first start, in an off-time.
        for index in (1, 2):
            boundary = event.start_ns + 5 * index * event.pwm.period_ns
            assert boundary <= triggers[index] < boundary + 50_000_000
            assert boundary - event.pwm.off_time * 1e9 <= loads[index][0] < boundary
        assert backend.status().applied_sequence == event.sequence
        wait_until(lambda: backend.status().running)  # its re-arm recorded once answered
    finally:
        assert backend.close(2.0)
    assert 'disarm_watchdog' not in profile.actions(), 'global: the other drivers rely on it'
    assert profile.actions()[-1] == 'stop'


def test_shared_list_counts_bound_the_time_a_dead_drivers_list_runs():
    from capsubot_driver.backends.scpi import rearm_boundary_ns, shared_list_count
    from capsubot_driver.schedule import quantise
    assert shared_list_count(quantise(0.1, 0.3, 5.0), 1.0) == 10
    assert shared_list_count(quantise(0.06, 0.5, 5.0), 1.0) == 16  # 0.96 s <= 1 s
    assert shared_list_count(quantise(0.8, 0.5, 5.0), 1.0) == 2  # two periods at least
    assert shared_list_count(quantise(0.001 * 2, 0.5, 5.0, step=0.001), 3600.0) == 4096
    pwm = quantise(0.1, 0.3, 5.0)
    assert rearm_boundary_ns(7, pwm, 10) == 7 + 5 * pwm.period_ns
    assert rearm_boundary_ns(7, pwm, 2) == 7 + pwm.period_ns


def test_a_stop_supersedes_a_pending_change_before_its_trigger():
    backend, profile, _ = make_backend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.2, command_timeout=10.0)
    try:
        backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
        backend.apply(core.stop('stop', time.time_ns()))
        wait_until(lambda: 'stop' in profile.actions())
        time.sleep(0.3)
        assert 'trigger' not in profile.actions()
        assert not backend.status().output_enabled
    finally:
        backend.close(2.0)


def test_a_fault_drops_the_schedule_and_reconnection_forces_the_output_off():
    backend, profile, transport = make_backend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
        wait_until(lambda: 'trigger' in profile.actions())
        profile.fail_next_readback = True
        wait_until(lambda: backend.status().fault_count == 1)
        status = backend.status()
        assert not status.connected and status.last_fault == 'peer gone' and not status.running
        assert status.fault_kind == 'link' and status.output_known
        assert profile.actions()[-1] == 'emergency_off'  # at once, on a fresh connection
        transport.refuse = True
        time.sleep(0.2)  # a few refused attempts with back-off
        transport.refuse = False
        wait_until(lambda: backend.status().connected)
        assert profile.actions().count('connect_safe') == 2
        assert profile.actions().count('trigger') == 1  # the old schedule does not resume
        assert backend.status().fault == ''
    finally:
        backend.close(2.0)


def test_sim_backend_mirrors_the_last_event():
    backend = SimBackend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    backend.apply(core.command(0.06, 0.5, 10.0, 1_000))
    assert backend.status().running and backend.status().connected
    assert backend.close(0.1) and not backend.status().output_enabled


def test_with_the_output_state_unknown_nothing_is_sent_until_the_watchdog_expired():
    backend, profile, transport = make_backend(watchdog_delay=0.3)
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
        wait_until(lambda: 'trigger' in profile.actions())
        profile.confirm_off = False
        profile.fail_next_readback = True
        wait_until(lambda: backend.status().fault_count == 1)
        assert not backend.status().output_known
        last_io = transport.last_io_ns
        opens_before = len(transport.opens)
        profile.confirm_off = True
        wait_until(lambda: backend.status().connected, timeout=5.0)
        first_retry = transport.opens[opens_before]
        assert (first_retry - last_io) / 1e9 >= 0.3 + WATCHDOG_QUIET_MARGIN_S - 0.01
        assert backend.status().output_known
    finally:
        backend.close(2.0)


def test_the_supply_turning_its_output_off_by_itself_is_a_protection_fault():
    backend, profile, _ = make_backend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
        wait_until(lambda: 'trigger' in profile.actions())
        profile.readback_disabled = True
        wait_until(lambda: backend.status().fault_count == 1)
        status = backend.status()
        assert status.fault_kind == 'protection' and 'by itself' in status.last_fault
        assert not status.running and profile.actions()[-1] == 'stop' and status.connected
    finally:
        backend.close(2.0)


def test_instrument_errors_are_counted_in_a_row_and_a_good_trigger_resets_the_count():
    backend, profile, _ = make_backend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    try:
        profile.load_error = 'instrument error after loading the list: -222,"Data out of range"'
        for expected in (1, 2):
            backend.apply(core.force_off('fault', time.time_ns()))
            backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
            wait_until(lambda e=expected: backend.status().consecutive_errors == e)
        assert backend.status().fault_kind == 'instrument' and profile.actions()[-1] == 'stop'
        profile.load_error = ''
        backend.apply(core.force_off('fault', time.time_ns()))
        backend.apply(core.command(0.06, 0.5, 10.0, time.time_ns()))
        wait_until(lambda: backend.status().running)
        assert backend.status().consecutive_errors == 0
    finally:
        backend.close(2.0)


def test_tighter_limits_are_programmed_into_the_supply():
    backend, profile, _ = make_backend()
    try:
        backend.set_limits(12.0, 1.0)
        wait_until(lambda: 'set_limits' in profile.actions())
        assert [d for _, a, d in profile.log if a == 'set_limits'] == [(12.0, 1.0, 0.5)]
    finally:
        backend.close(2.0)


def test_start_raises_when_the_supply_cannot_be_reached_or_refuses_the_limits():
    profile, transport = FakeProfile(), FakeTransport()
    transport.refuse = True
    backend = ScpiBackend(transport, profile, SupplySetup(1, 20.0, 2.0, 1.0), readback_period=0.05)
    with pytest.raises(ConnectionFault, match='refused'):
        backend.start()
    transport.refuse = False
    profile.connect_error = InstrumentError('max_voltage 30 V above the rating')
    with pytest.raises(InstrumentError, match='rating'):
        backend.start()
    assert not backend.status().connected


def test_sim_backend_reports_a_schedule_the_simulator_rejected():
    backend = SimBackend()
    core = DriverCore(0.001, Limits(60.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    event = core.command(0.06, 0.5, 50.0, 1_000)
    backend.apply(event)
    backend.observe_simulator({'last_rejection': f'schedule {event.sequence} rejected: 50 V above '
                                                  'max_voltage 20 V', 'pending': ''})
    status = backend.status()
    assert not status.running and not status.output_enabled
    assert status.fault_kind == 'instrument' and status.fault_count == 1
    assert 'simulator rejected schedule' in status.fault and status.consecutive_errors == 1
    backend.observe_simulator({'last_rejection': f'schedule {event.sequence} rejected: x'})
    assert backend.status().fault_count == 1  # reported once
    accepted = core.command(0.06, 0.5, 10.0, 2_000)
    backend.apply(accepted)
    backend.observe_simulator({'last_rejection': f'schedule {event.sequence} rejected: x',
                               'pending': f'{accepted.sequence}@1.0'})
    assert backend.status().running and backend.status().consecutive_errors == 0


def test_sim_backend_counts_late_starts_of_an_output_only():
    backend = SimBackend()
    core = DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=0.005, command_timeout=10.0)
    off = core.force_off('configure', 1_000)
    backend.apply(off)
    backend.observe_simulator({'last_late': f'schedule {off.sequence} late: in the past'})
    assert backend.status().late_schedules == 0  # an off schedule takes effect at once anyway
    on = core.command(0.06, 0.5, 10.0, 2_000)
    backend.apply(on)
    backend.observe_simulator({'last_late': f'schedule {on.sequence} late: 0.01 s in the past'})
    backend.observe_simulator({'last_late': f'schedule {on.sequence} late: 0.01 s in the past'})
    assert backend.status().late_schedules == 1
