"""DriverCore: limits, glitch-free changes on period boundaries, stops and the watchdog."""
import math

import pytest

from capsubot_driver.core import CommandRejected, DriverCore, Limits, watchdog_timing_problem

MS = 1_000_000
T0 = 1_000_000_000_000  # an arbitrary clock origin (ns)


def make_core(**overrides) -> DriverCore:
    settings = dict(step=0.001, limits=Limits(max_voltage=20.0, min_period=0.01, max_period=1.0),
                    lead_time=0.005, command_timeout=0.5)
    settings.update(overrides)
    return DriverCore(**settings)


def test_first_command_starts_after_the_lead_time():
    core = make_core()
    event = core.command(0.06, 0.7, 12.0, T0)
    assert event.sequence == 1 and event.reason == 'command'
    assert event.start_ns == T0 + 5 * MS
    assert event.pwm.period_steps == 60 and event.pwm.on_steps == 42


@pytest.mark.parametrize('command, message', [
    ((0.06, 0.7, 25.0), 'amplitude 25 V above max_voltage 20 V'),
    ((0.005, 0.7, 5.0), 'period 0.005 s below min_period 0.01 s'),
    ((1.5, 0.7, 5.0), 'period 1.5 s above max_period 1 s'),
    ((0.06, 0.001, 5.0), 'duty 0.001 rounds to no pulse'),
    ((0.06, 1.2, 5.0), r'duty must be in \(0, 1\)'),
    ((0.06, 0.5, math.nan), 'amplitude must be a finite voltage'),
    ((0.06, 0.5, -1.0), 'amplitude must be a finite voltage'),
])
def test_commands_beyond_limits_are_rejected_and_change_nothing(command, message):
    core = make_core()
    running = core.command(0.06, 0.5, 10.0, T0)
    with pytest.raises(CommandRejected, match=message):
        core.command(*command, T0 + 10 * MS)
    assert core.latest is running
    assert core.sequence == 1
    assert core.last_rejection and core.stop_reason == ''


def test_quantised_period_is_checked_against_the_limits_too():
    core = make_core(limits=Limits(max_voltage=20.0, min_period=0.0103, max_period=1.0))
    with pytest.raises(CommandRejected, match='quantised period 0.01 s below min_period 0.0103 s'):
        core.command(0.0103, 0.5, 5.0, T0)


def test_output_check_of_the_backend_rejects_before_anything_changes():
    core = make_core(output_check=lambda pwm: 'dwell too long' if pwm.period > 0.5 else '')
    with pytest.raises(CommandRejected, match='dwell too long'):
        core.command(0.8, 0.5, 5.0, T0)
    assert core.latest is None


def test_change_starts_on_the_next_period_boundary_of_the_running_schedule():
    core = make_core()
    first = core.command(0.06, 0.7, 12.0, T0)
    # 100 ms later, 2 ms into the second period's on-time... next boundary is first + 2 periods.
    second = core.command(0.1, 0.3, 12.0, T0 + 100 * MS)
    assert second.start_ns == first.start_ns + 2 * 60 * MS
    assert second.start_ns >= T0 + 100 * MS + 5 * MS
    # A change 1 ms before a boundary cannot make it (lead 5 ms): the one after.
    third = core.command(0.06, 0.5, 12.0, second.start_ns + 99 * MS)
    assert third.start_ns == second.start_ns + 2 * 100 * MS


def test_a_newer_command_supersedes_a_schedule_that_has_not_started():
    core = make_core()
    first = core.command(0.06, 0.7, 12.0, T0)
    pending = core.command(0.1, 0.3, 12.0, first.start_ns + 10 * MS)
    assert pending.start_ns == first.start_ns + 60 * MS
    newer = core.command(0.08, 0.3, 12.0, first.start_ns + 20 * MS)
    assert newer.start_ns == pending.start_ns  # same boundary of the running one
    assert core.in_effect(newer.start_ns) is newer
    assert core.in_effect(newer.start_ns - 1) is first


def test_repeated_equal_command_emits_nothing_but_feeds_the_watchdog():
    core = make_core()
    core.command(0.06, 0.7, 12.0, T0)
    assert core.command(0.0601, 0.7, 12.0, T0 + 300 * MS) is None  # same grid schedule
    assert core.check_watchdog(T0 + 700 * MS) is None
    stop = core.check_watchdog(T0 + 801 * MS)
    assert stop.reason == 'watchdog' and stop.pwm is None
    assert core.stop_reason == 'watchdog: no command for 0.50 s'
    assert core.check_watchdog(T0 + 900 * MS) is None  # once


def test_rejected_commands_do_not_feed_the_watchdog():
    core = make_core()
    core.command(0.06, 0.7, 12.0, T0)
    with pytest.raises(CommandRejected):
        core.command(0.06, 0.7, 99.0, T0 + 400 * MS)
    assert core.check_watchdog(T0 + 501 * MS).reason == 'watchdog'


def test_the_command_watchdog_cannot_be_disabled():
    with pytest.raises(ValueError, match='command_timeout must be > 0 s'):
        make_core(command_timeout=0.0)


def test_a_tiny_amplitude_is_rejected_and_zero_stops():
    core = make_core()
    with pytest.raises(CommandRejected, match=r'amplitude 4\.94066e-324 V is below 0\.001 V'):
        core.command(0.06, 0.7, 5e-324, T0)
    assert core.latest is None
    assert core.command(0.06, 0.7, 0.0, T0).pwm is None and core.last_rejection == ''


def test_last_rejection_clears_when_a_command_is_accepted():
    core = make_core()
    with pytest.raises(CommandRejected):
        core.command(0.06, 0.7, 99.0, T0)
    assert 'max_voltage' in core.last_rejection
    core.command(0.06, 0.7, 12.0, T0 + MS)
    assert core.last_rejection == ''


@pytest.mark.parametrize('new, loosens', [
    (Limits(10.0, 0.02, 0.5), ''),
    (Limits(20.0, 0.01, 1.0), ''),
    (Limits(25.0, 0.01, 1.0), 'max_voltage 25 V is above the current 20 V'),
    (Limits(20.0, 0.005, 1.0), 'min_period 0.005 s is below the current 0.01 s'),
    (Limits(20.0, 0.01, 2.0), 'max_period 2 s is above the current 1 s'),
])
def test_limits_say_how_new_ones_loosen_them(new, loosens):
    assert Limits(20.0, 0.01, 1.0).loosening(new) == loosens


def test_zero_amplitude_stops_immediately_with_any_period_and_duty():
    core = make_core()
    core.command(0.06, 0.7, 12.0, T0)
    stop = core.command(0.0, 0.0, 0.0, T0 + 33 * MS)
    assert stop.pwm is None and stop.reason == 'stop' and stop.start_ns == T0 + 33 * MS
    assert core.stop_reason == ''
    assert core.command(0.0, 0.0, 0.0, T0 + 40 * MS) is None  # already off
    restart = core.command(0.06, 0.7, 12.0, T0 + 50 * MS)
    assert restart.start_ns == T0 + 55 * MS  # from stopped: now + lead


def test_in_lockstep_commanded_and_watchdog_stops_start_after_the_lead():
    core = make_core(lead_time=0.1)
    core.stops_after_lead = True
    core.command(0.06, 0.7, 12.0, T0)
    stop = core.command(0.0, 0.0, 0.0, T0 + 33 * MS)
    assert stop.stamp_ns == T0 + 33 * MS and stop.start_ns == T0 + 133 * MS
    core.command(0.06, 0.7, 12.0, T0 + 200 * MS)
    watchdog = core.check_watchdog(T0 + 800 * MS)
    assert watchdog.reason == 'watchdog' and watchdog.start_ns == T0 + 900 * MS
    forced = core.force_off('deactivate', T0 + 950 * MS, 'deactivated')
    assert forced.start_ns == T0 + 950 * MS  # lifecycle and faults: at once, always


def test_stop_supersedes_a_pending_change():
    core = make_core()
    first = core.command(0.06, 0.7, 12.0, T0)
    core.command(0.1, 0.3, 12.0, first.start_ns + 10 * MS)
    stop = core.force_off('deactivate', first.start_ns + 20 * MS, 'deactivated')
    assert core.in_effect(first.start_ns + 200 * MS) is stop


def test_lowering_a_limit_below_the_running_schedule_stops_it():
    core = make_core()
    core.command(0.06, 0.7, 12.0, T0)
    assert core.set_limits(Limits(15.0, 0.01, 1.0), T0 + MS) is None
    stop = core.set_limits(Limits(10.0, 0.01, 1.0), T0 + 2 * MS)
    assert stop.reason == 'limits' and 'max_voltage 10 V' in core.stop_reason


def test_clock_jumping_back_stops_the_output():
    core = make_core()
    core.command(0.06, 0.7, 12.0, T0)
    stop = core.check_watchdog(T0 - 1000 * MS)
    assert stop.reason == 'clock' and 'jumped back' in core.stop_reason


def test_sequences_continue_from_first_sequence():
    core = make_core(first_sequence=7)
    assert core.force_off('configure', T0).sequence == 7
    assert core.command(0.06, 0.7, 12.0, T0).sequence == 8


@pytest.mark.parametrize('limits', [(0.0, 0.01, 1.0), (20.0, 0.0, 1.0), (20.0, 0.5, 0.1)])
def test_invalid_limits_are_refused(limits):
    with pytest.raises(ValueError):
        Limits(*limits)


@pytest.mark.parametrize('timings, problem', [
    # (instrument_watchdog_delay, 1/readback_rate, supervision_deadline[, query_delay])
    ((1.0, 0.2, 0.5), ''),
    ((1.0, 0.2, 0.79, 0.0), ''),
    ((0.0, 5.0, 30.0), ''),  # not armed: checked by the node (override needed)
    ((0.0, 0.2, 0.25), 'leaves a read-back no time to be answered'),  # armed or not
    ((1.0, 0.6, 0.8), 'too slow to keep the instrument watchdog'),
    ((1.0, 0.2, 0.8), '1/readback_rate + supervision_deadline = 1 s must be below'),
    ((1.0, 0.2, 0.5, 0.3), 'needs >= 1/readback_rate + query_delay + 0.1 s = 0.6 s'),
    ((2.0, 0.5, 1.0), ''),
])
def test_scpi_timings_are_checked_against_the_instrument_watchdog(timings, problem):
    found = watchdog_timing_problem(*timings)
    assert (problem in found) if problem else found == ''
