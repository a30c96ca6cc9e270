"""The keep-up monitor of `capsubot up`: what counts as falling behind the clock."""
from capsubot_bringup.keep_up import KeepUpMonitor

S = 1_000_000_000


def test_a_suite_that_keeps_up_reports_nothing():
    monitor = KeepUpMonitor(sim_time=True, real_time_factor=2.0)
    monitor.simulator_diagnostics({'real_time_factor_achieved': '1.97', 'late': '0'})
    for k in range(100):
        monitor.controller_status(k * S // 20, '')
    monitor.schedule(False, 'stop')
    monitor.schedule(False, 'deactivate')
    assert monitor.keeping_up and monitor.take_new() == []
    assert monitor.summary() == 'the suite kept up with its clock'


def test_a_slow_simulator_in_simulated_time_is_reported_with_the_rates():
    monitor = KeepUpMonitor(sim_time=True, real_time_factor=5.0)
    monitor.simulator_diagnostics({'real_time_factor_achieved': '3.10'})
    monitor.simulator_diagnostics({'real_time_factor_achieved': '2.50'})
    [problem] = monitor.take_new()
    assert problem.key == 'simulator_rate' and problem.count == 2 and problem.worst == 2.5
    assert '2.50x real time instead of the requested 5x' in monitor.summary()


def test_a_lockstep_clock_slower_than_its_bound_is_no_problem_but_late_schedules_are():
    monitor = KeepUpMonitor(sim_time=True, real_time_factor=4.0)
    monitor.simulator_diagnostics({'real_time_factor_achieved': '1.20', 'pacing': 'lockstep'})
    assert monitor.keeping_up
    monitor.simulator_diagnostics({'real_time_factor_achieved': '1.20', 'pacing': 'lockstep',
                                   'late': '1'})
    assert [p.key for p in monitor.take_new()] == ['late_schedules']


def test_paused_simulation_is_not_falling_behind():
    monitor = KeepUpMonitor(sim_time=True, real_time_factor=1.0)
    monitor.simulator_diagnostics({'real_time_factor_achieved': '0.000', 'paused': 'True'})
    assert monitor.keeping_up


def test_late_states_count_in_real_time_only():
    real_time = KeepUpMonitor(sim_time=False, real_time_factor=1.0)
    real_time.simulator_diagnostics({'state_lateness_max_ms': '85.0'})
    assert [p.key for p in real_time.take_new()] == ['simulator_late']
    simulated = KeepUpMonitor(sim_time=True, real_time_factor=1.0)
    simulated.simulator_diagnostics({'state_lateness_max_ms': '85.0'})
    assert simulated.keeping_up


def test_each_new_late_schedule_is_counted_once():
    monitor = KeepUpMonitor(sim_time=False, real_time_factor=1.0)
    for late in ('0', '2', '2', '3'):
        monitor.simulator_diagnostics({'late': late})
    assert monitor.problems['late_schedules'].count == 2
    assert '1 more schedule(s)' in monitor.problems['late_schedules'].text


def test_watchdog_stop_and_controller_gap_are_falling_behind():
    monitor = KeepUpMonitor(sim_time=False, real_time_factor=1.0, controller_rate=20.0)
    monitor.controller_status(0, '')
    monitor.controller_status(S // 20, '')
    monitor.controller_status(S // 20 + int(0.7 * S), '')  # 0.7 s without a status
    monitor.schedule(False, 'watchdog')
    keys = {p.key for p in monitor.take_new()}
    assert keys == {'controller_gap', 'watchdog'}
    assert monitor.problems['controller_gap'].worst == 0.7


def test_a_cmd_vel_timeout_counts_once_commands_come_again():
    monitor = KeepUpMonitor(sim_time=False, real_time_factor=1.0)
    monitor.controller_status(0, 'no /cmd_vel for 1.00 s: stopped')
    monitor.controller_status(S // 20, 'no /cmd_vel for 1.00 s: stopped')
    assert monitor.keeping_up  # the user may simply have stopped publishing
    monitor.controller_status(2 * S // 20, '')
    assert monitor.problems['cmd_vel_gap'].count == 1
