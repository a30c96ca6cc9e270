"""Analysis as in sect. 7: x_t/t per stretch, the eq. (15) fit and its intervals, the symmetry check."""
from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

from capsubot_bag import cli, rosbag2
from capsubot_bag.analysis.health import find_stamp_gaps, health_text, recorder_drops, recording_health
from capsubot_bag.analysis.loading import Command, Recording
from capsubot_bag.analysis.report import analyze_bag, summary_text
from capsubot_bag.analysis.stretches import Stretch, VelocityEstimate, measure_velocity, split_stretches
from capsubot_bag.analysis.sweeps import Eq15Fit, central_symmetry, eq15, find_sweeps, fit_eq15, sign_changes
from capsubot_bag.analysis.tables import markdown_table
from capsubot_bag.analysis.tracking import command_tracking_report

TRUE = {'A': 0.01, 'tau_c': 0.52, 'omega_s': 0.35}
DUTIES = np.round(np.arange(0.1, 0.901, 0.05), 3)


def _noisy_curve(seed: int, noise: float = 5e-4, true=TRUE, duties=DUTIES):
    rng = np.random.default_rng(seed)
    return duties, eq15(duties, true['A'], true['tau_c'], true['omega_s']) + rng.normal(0, noise, len(duties))


def test_fit_recovers_the_parameters_within_their_intervals():
    tau, velocity = _noisy_curve(seed=3)
    fit = fit_eq15(tau, velocity)
    for name, value in TRUE.items():
        assert fit.contains(name, value), (name, value, fit.ci95[name])
        low, high = fit.ci95[name]
        assert high - low < 0.2 * abs(value), 'the interval is informative'
    assert fit.n == len(tau) and fit.dof == len(tau) - 3
    assert fit.residual_std == pytest.approx(5e-4, rel=0.5)


def test_the_95_percent_intervals_cover_the_truth_about_95_percent_of_the_time():
    seeds = range(60)
    covered = dict.fromkeys(TRUE, 0)
    for seed in seeds:
        fit = fit_eq15(*_noisy_curve(seed))
        for name, value in TRUE.items():
            covered[name] += fit.contains(name, value)
    for name, count in covered.items():
        assert 0.85 * len(seeds) <= count <= len(seeds), (name, count)


def test_a_negative_amplitude_and_the_sign_convention():
    true = {'A': -0.028, 'tau_c': 0.53, 'omega_s': 0.33}
    fit = fit_eq15(*_noisy_curve(seed=5, noise=1e-3, true=true))
    assert fit.omega_s > 0
    for name, value in true.items():
        assert fit.contains(name, value), (name, fit.values())


def test_too_few_points_are_refused():
    with pytest.raises(ValueError, match='at least 4'):
        fit_eq15([0.2, 0.4, 0.6], [0.0, 1.0, 0.0])


def test_symmetry_check_tells_a_centred_curve_from_a_shifted_one():
    centred = fit_eq15(*_noisy_curve(seed=2, true={'A': 0.01, 'tau_c': 0.5, 'omega_s': 0.35}))
    tau, velocity = _noisy_curve(seed=2, true={'A': 0.01, 'tau_c': 0.5, 'omega_s': 0.35})
    check = central_symmetry(centred, tau, velocity)
    assert check['half_within_ci95']
    assert len(check['pairs']) == 8
    assert check['pair_sum_rms_relative'] < 0.2
    shifted = central_symmetry(fit_eq15(*_noisy_curve(seed=2, noise=2e-4)))
    assert not shifted['half_within_ci95']
    assert shifted['deviation_from_half'] == pytest.approx(0.02, abs=0.005)


def test_x_t_over_t_over_whole_periods_removes_the_oscillation():
    period, velocity = 0.1, 0.004
    time = np.arange(0.0, 3.0, 0.002)
    position = velocity * time + 2e-3 * np.sin(2 * np.pi * time / period + 0.3)
    estimate = measure_velocity(time, position, 0.5, 2.97, period)
    assert estimate.periods == 24
    assert estimate.t_end == pytest.approx(0.5 + 24 * period)
    assert estimate.velocity == pytest.approx(velocity, rel=1e-6)
    assert estimate.slope == pytest.approx(velocity, rel=1e-6)
    naive = (np.interp(2.97, time, position) - np.interp(0.5, time, position)) / 2.47
    assert abs(naive - velocity) > 100 * abs(estimate.velocity - velocity)


def test_a_camera_sparse_for_the_period_is_measured_from_every_frame():
    # 60 frames a second of a 74 ms period with a sharp vibration (stuck, then a jerk), 10 %
    # of the frames missing and three in a row gone at the window's end: the period
    # boundaries interpolated between frames miss the vibration, the fit to every frame does not.
    period, velocity = 0.074, 0.006
    rng = np.random.default_rng(7)
    time = np.arange(0.0, 4.0, 1.0 / 60.0)
    phase = (time / period) % 1.0
    position = velocity * time + 5e-4 * np.where(phase > 0.7, np.sin(np.pi * (phase - 0.7) / 0.3), 0.0)
    keep = rng.random(len(time)) > 0.1
    keep &= np.abs(time - (0.5 + 40 * period)) > 0.03
    estimate = measure_velocity(time[keep], position[keep], 0.5, 3.5, period)
    assert estimate.sparse and estimate.periods == 40
    assert estimate.velocity == pytest.approx(velocity, rel=1e-3)
    assert estimate.velocity_uncertainty < 1e-3 * velocity
    boundaries = 0.5 + period * np.arange(41)
    strobe = np.interp(boundaries, time[keep], position[keep])
    interpolated = (strobe[-1] - strobe[0]) / (40 * period)
    assert abs(interpolated / velocity - 1) > 0.005
    dense = np.arange(0.0, 4.0, 0.001)
    assert not measure_velocity(dense, velocity * dense, 0.5, 3.5, period).sparse


def test_a_window_without_a_whole_period_is_not_measured():
    time = np.linspace(0.0, 1.0, 101)
    assert measure_velocity(time, time, 0.5, 0.55, period=0.1) is None
    assert measure_velocity(time, time, 2.0, 3.0, period=None) is None


def _command(start, duty=0.5, amplitude=12.0, enabled=True, period=0.1):
    return Command(start, period, duty, amplitude, enabled)


def test_stretches_merge_repeated_commands_and_measure_stops_without_periods():
    time = np.arange(0.0, 6.0, 0.01)
    housing = np.where(time < 4.0, 0.01 * time, 0.04)
    recording = Recording(time, housing, housing, [
        _command(0.0, 0.3), _command(2.0, 0.3), _command(2.0, 0.6), _command(4.0, enabled=False)])
    stretches = split_stretches(recording, settle=0.5)
    assert [(s.start, s.end, s.command.duty) for s in stretches] == [(0.0, 2.0, 0.3), (2.0, 4.0, 0.6),
                                                                     (4.0, float(time[-1]), 0.5)]
    assert stretches[0].estimate.velocity == pytest.approx(0.01)
    assert stretches[0].estimate.t_start == pytest.approx(0.5)
    stopped = stretches[2]
    assert not stopped.command.driving and stopped.estimate.periods == 0
    assert stopped.estimate.velocity == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match='settle'):
        split_stretches(recording, settle=-1.0)


def test_sweeps_are_found_over_duty_and_over_period():
    def stretch(i, period, duty):
        estimate = VelocityEstimate(0, 1, 0, 0.001 * i, 1e-5, 0, 0, 10, 100)
        return Stretch(i, i, i + 1, _command(i, duty, period=period), estimate)
    stretches = [stretch(i, 0.1, d) for i, d in enumerate((0.2, 0.4, 0.6, 0.8))]
    stretches += [stretch(10 + i, p, 0.3) for i, p in enumerate((0.05, 0.07, 0.09))]
    sweeps = {(s.kind, s.fixed): s for s in find_sweeps(stretches)}
    assert set(sweeps) == {('duty', 0.1), ('period', 0.3)}
    assert sweeps[('duty', 0.1)].x.tolist() == [0.2, 0.4, 0.6, 0.8]
    assert sweeps[('period', 0.3)].x.tolist() == [0.05, 0.07, 0.09]


def capsubot(argv) -> int:
    """`capsubot ARGV` with the package's own subcommands (capsubot_bag.cli)."""
    parser = argparse.ArgumentParser(prog='capsubot')
    cli.add_subcommands(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_analyze_namespace_reads_that_robots_topics(tmp_path, synthetic_sweep, capsys):
    import json

    sweep = synthetic_sweep(dwell=1.0)
    sweep.write(tmp_path / 'sweep', namespace='/a')
    assert capsubot(['analyze', str(tmp_path / 'sweep'), '--out', str(tmp_path / 'out'),
                 '--no-plots', '--no-model', '--json']) == 1, 'no /capsubot/tracking in the bag'
    assert 'capsubot/tracking' in capsys.readouterr().err
    assert capsubot(['analyze', str(tmp_path / 'sweep'), '--namespace', '/a', '--out', str(tmp_path / 'out'),
                 '--no-plots', '--no-model', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['tracking_topic'] == '/a/capsubot/tracking'
    assert [row['duty'] for row in report['stretches'] if row['driving']] == pytest.approx(sweep.duties)


def test_sign_changes_are_interpolated():
    assert sign_changes([0.05, 0.07, 0.09], [-1.0, 1.0, 3.0]) == [pytest.approx(0.06)]


def test_a_synthetic_sweep_bag_gives_back_its_velocities_and_parameters(tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(dwell=2.0)
    sweep.write(tmp_path / 'sweep')
    report = analyze_bag(tmp_path / 'sweep', tmp_path / 'out', settle=0.3)

    driving = [row for row in report['stretches'] if row['driving']]
    assert [row['duty'] for row in driving] == pytest.approx(sweep.duties)
    for row in driving:
        true = sweep.velocity(row['duty'])
        assert abs(row['velocity_m_s'] - true) <= 5 * row['velocity_uncertainty_m_s'] + 1e-6, row
        assert row['periods'] == 17 and row['window_start_s'] == pytest.approx(row['start_s'] + 0.3)
    [stopped] = [row for row in report['stretches'] if not row['driving']]
    assert abs(stopped['velocity_m_s']) < 1e-4

    [result] = report['sweeps']
    assert result['kind'] == 'duty' and result['fixed'] == pytest.approx(0.1)
    fit = Eq15Fit.from_dict(result['fit'])
    for name, value in sweep.true.items():
        assert fit.contains(name, value), (name, fit.values(), fit.ci95[name])
    assert result['symmetry']['deviation_from_half'] == pytest.approx(0.02, abs=0.002)
    assert result['sign_changes'] == pytest.approx([0.17, 0.52, 0.87], abs=0.01)
    if result['model'] is not None:  # capsubot_sim present: the model curve is there, finite
        assert np.isfinite(result['model']['velocity']).sum() > 30
        assert result['fit']['period_dimensionless'] > 0

    files = report['files']
    with open(files['stretches_csv']) as stream:
        assert len(list(csv.DictReader(stream))) == len(report['stretches'])
    assert json.loads(open(files['report_json']).read()) == report
    assert 'Std. error' in open(files['table3_md']).read()
    for key in ('timeline_png', 'sweep_0_png'):
        assert open(files[key], 'rb').read(8) == b'\x89PNG\r\n\x1a\n'
    text = summary_text(report)
    assert 'tau_c' in text and 'central symmetry' in text


def test_velocity_commands_against_achieved_velocity(tmp_path, typestore):
    types = typestore.types
    profile = [(0.0, 0.02), (2.0, 0.0), (3.0, -0.01)]
    with rosbag2.BagWriter(tmp_path / 'bag') as bag:
        bag.add_topic(rosbag2.TopicMetadata('/cmd_vel', 'geometry_msgs/msg/Twist', []))
        bag.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking', []))
        for start, value in profile:
            for repeat in range(3):  # re-sent commands merge into one stretch
                twist = types['geometry_msgs/msg/Twist'](
                    linear=types['geometry_msgs/msg/Vector3'](x=value, y=0.0, z=0.0),
                    angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0))
                bag.write('/cmd_vel', bytes(typestore.serialize_cdr(twist, 'geometry_msgs/msg/Twist')),
                          int((start + 0.1 * repeat) * 1e9))
        position = 0.0
        for k in range(500):
            t = k * 0.01
            velocity = 0.02 if t < 2.0 else (0.0 if t < 3.0 else -0.01)
            stamp = types['builtin_interfaces/msg/Time'](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            message = types['capsubot_msgs/msg/Tracking'](
                header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), housing=position, core=0.0)
            bag.write('/capsubot/tracking', bytes(typestore.serialize_cdr(message, 'capsubot_msgs/msg/Tracking')),
                      int(t * 1e9))
            position += velocity * 0.01
    report = command_tracking_report(tmp_path / 'bag', tmp_path / 'out', settle=0.1)
    assert [row['commanded_m_s'] for row in report.rows] == [0.02, 0.0, -0.01]
    assert [row['velocity_m_s'] for row in report.rows] == pytest.approx([0.02, 0.0, -0.01], abs=1e-3)
    assert report.markdown.startswith('| stretch | start_s | end_s | ended_by | commanded_m_s | '
                                      'velocity_m_s |')
    assert [row['ended_by'] for row in report.rows] == ['next command', 'next command',
                                                        'end of recording']
    assert all(open(p, 'rb').read(1) for p in report.files)


def _write_schedule(bag, types, typestore, start: float, on: bool, reason: str, sequence: int):
    stamp = types['builtin_interfaces/msg/Time'](sec=int(start), nanosec=int(round((start % 1) * 1e9)))
    message = types['capsubot_msgs/msg/VoltageSchedule'](
        header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), sequence=sequence,
        start_time=stamp, step=0.001, voltages=np.array([12.0, 0.0] if on else [], dtype=np.float64),
        output_enabled=on, reason=reason, requested_period=0.002 if on else 0.0,
        requested_duty=0.5 if on else 0.0, amplitude=12.0 if on else 0.0,
        period=0.002 if on else 0.0, duty=0.5 if on else 0.0, on_steps=1 if on else 0)
    bag.write('/capsubot/schedule', bytes(typestore.serialize_cdr(
        message, 'capsubot_msgs/msg/VoltageSchedule')), int(start * 1e9))


def test_last_moving_stretch_ends_at_the_output_off_not_at_the_end_of_the_bag(tmp_path, typestore):
    # +0.02 m/s from 0 s, the final stop at 4 s, the suite stopped (deactivate)
    # at 4.5 s, then 5 s of idle recording: the moving stretch is measured up to
    # the stop command only, and the table ends with the final stop, which
    # ends where the suite turned the output off.
    types = typestore.types
    with rosbag2.BagWriter(tmp_path / 'bag') as bag:
        for topic, kind in (('/cmd_vel', 'geometry_msgs/msg/Twist'),
                            ('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'),
                            ('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule')):
            bag.add_topic(rosbag2.TopicMetadata(topic, kind, []))
        for start, value in ((0.0, 0.02), (4.0, 0.0)):
            twist = types['geometry_msgs/msg/Twist'](
                linear=types['geometry_msgs/msg/Vector3'](x=value, y=0.0, z=0.0),
                angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0))
            bag.write('/cmd_vel', bytes(typestore.serialize_cdr(twist, 'geometry_msgs/msg/Twist')),
                      int(start * 1e9))
        for sequence, (start, on, reason) in enumerate(
                ((0.01, True, 'command'), (4.01, False, 'stop'), (4.5, False, 'deactivate')), 1):
            _write_schedule(bag, types, typestore, start, on, reason, sequence)
        position = 0.0
        for k in range(1000):
            t = k * 0.01
            stamp = types['builtin_interfaces/msg/Time'](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            message = types['capsubot_msgs/msg/Tracking'](
                header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), housing=position, core=0.0)
            bag.write('/capsubot/tracking', bytes(typestore.serialize_cdr(message, 'capsubot_msgs/msg/Tracking')),
                      int(t * 1e9))
            position += (0.02 if t < 4.01 else 0.0) * 0.01
    report = command_tracking_report(tmp_path / 'bag', tmp_path / 'out', settle=1.0)
    moving, stop = report.rows
    assert moving['commanded_m_s'] == 0.02 and moving['ended_by'] == 'next command'
    assert moving['end_s'] == pytest.approx(4.0)
    assert moving['velocity_m_s'] == pytest.approx(0.02, rel=1e-3)
    assert stop['commanded_m_s'] == 0.0 and stop['ended_by'] == 'output off (deactivate)'
    assert stop['end_s'] == pytest.approx(4.5)


def _stretches(commands, schedules, last=100.0):
    """(start, end, ended_by) of the velocity stretches of commands (s, m/s) and schedules
    (start s, output on, reason)."""
    time = np.arange(0.0, last + 1e-9, 0.01)
    recording = Recording(time, np.zeros_like(time), np.zeros_like(time),
                          [Command(t, 0.1, 0.5, 12.0 if on else 0.0, on, number, reason)
                           for number, (t, on, reason) in enumerate(schedules, 1)],
                          velocity_commands=[(t, v, 0) for t, v in commands])
    return [(s.start, s.end, s.ended_by) for s in split_stretches(recording)
            if not math.isnan(s.commanded)]


def test_a_watchdog_the_output_came_back_from_does_not_end_a_stretch():
    schedules = [(1.0, True, 'command'), (3.0, False, 'watchdog'), (3.5, True, 'command'),
                 (8.0, False, 'stop')]
    assert _stretches([(0.9, 0.01), (8.0, 0.0)], schedules, 9.0) == [
        (0.9, 8.0, 'next command'), (8.0, 9.0, 'end of recording')]


def test_a_watchdog_that_stopped_the_output_for_good_ends_the_stretch():
    schedules = [(1.0, True, 'command'), (3.0, False, 'watchdog')]
    assert _stretches([(0.9, 0.01), (6.0, -0.01)], schedules) == [
        (0.9, 3.0, 'output off (watchdog)'), (6.0, 100.0, 'end of recording')]


def test_a_command_the_output_never_followed_keeps_its_whole_stretch():
    # e.g. a velocity below the slowest reachable point: the table must show it.
    assert _stretches([(0.0, 1e-6), (5.0, 0.0)], [(0.01, False, 'stop')], 6.0) == [
        (0.0, 5.0, 'next command'), (5.0, 6.0, 'end of recording')]


def test_the_final_stop_ended_by_a_deactivation_after_the_last_sample_says_so():
    # The simulator's last tracking sample can precede the driver's final off schedule.
    schedules = [(1.0, True, 'command'), (5.0, False, 'stop'), (9.5, False, 'deactivate')]
    assert _stretches([(0.9, 0.01), (5.0, 0.0)], schedules, 9.0) == [
        (0.9, 5.0, 'next command'), (5.0, 9.0, 'output off (deactivate)')]


def test_tables_show_epoch_times_to_the_millisecond():
    table = markdown_table([{'start_s': 1797427654.9549, 'velocity_m_s': 0.0079901234}])
    assert '| 1797427654.955 | 0.00799012 |' in table


# -- completeness of a recording ---------------------------------------------------------------

def test_stamp_gaps_are_found_with_their_sizes():
    period = 1_000_000  # 1 kHz, ns
    stamps = [10 ** 12 + k * period for k in range(1000) if not (100 <= k < 110 or k == 500)]
    gaps = find_stamp_gaps('/capsubot/state', np.array(stamps + [stamps[3]]))
    assert gaps.period_s == pytest.approx(1e-3)
    assert [(round(g[1] * 1e3, 6), g[2]) for g in gaps.gaps] == [(11.0, 10), (2.0, 1)]
    assert gaps.missing == 11 and gaps.largest_s == pytest.approx(0.011) and gaps.duplicates == 1
    inside = find_stamp_gaps('/capsubot/state', np.array(stamps), window=(1000.0003, 1000.099))
    assert inside.gaps == [] and inside.messages == 99
    assert find_stamp_gaps('/x', np.array([1, 2])) is None


def _state_bag(path, typestore, skip=(), report=None):
    types = typestore.types
    with rosbag2.BagWriter(path) as bag:
        bag.add_topic(rosbag2.TopicMetadata('/capsubot/state', 'capsubot_msgs/msg/CapsuleState', []))
        bag.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking', []))
        for k in range(600):
            if k in skip:
                continue
            t_ns = 5 * 10 ** 9 + k * 1_000_000
            stamp = types['builtin_interfaces/msg/Time'](sec=t_ns // 10 ** 9, nanosec=t_ns % 10 ** 9)
            header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='rail')
            state = types['capsubot_msgs/msg/CapsuleState'](
                header=header, x=0.0, x_dot=0.0, xi=0.0, xi_dot=0.0, force=0.0, friction=0.0, voltage=0.0,
                stuck=True)
            bag.write('/capsubot/state', bytes(typestore.serialize_cdr(state, 'capsubot_msgs/msg/CapsuleState')), t_ns)
            if k % 4 == 0:
                tracking = types['capsubot_msgs/msg/Tracking'](header=header, housing=0.0, core=0.0)
                bag.write('/capsubot/tracking',
                          bytes(typestore.serialize_cdr(tracking, 'capsubot_msgs/msg/Tracking')), t_ns)
        if report is not None:
            bag.custom_data['capsubot_recording_report'] = json.dumps(report)


def test_recording_health_reads_the_gaps_and_the_recorders_report(tmp_path, typestore):
    report = {'topics': [{'topic': '/capsubot/state', 'received': 590, 'written': 590, 'dropped': 10,
                          'dropped_by_reason': {'missed_in_dds': 10}, 'sent_before_matching': 0}],
              'totals': {'received': 590, 'written': 590, 'dropped': 10}, 'log_time': 'wall'}
    _state_bag(tmp_path / 'bag', typestore, skip=range(200, 210), report=report)
    health = recording_health(tmp_path / 'bag')
    assert health['drops']['source'] == 'metadata.yaml custom_data'
    assert health['drops']['totals']['dropped'] == 10
    gaps = {g['topic']: g for g in health['stamp_gaps']}
    assert gaps['/capsubot/state']['missing'] == 10 and gaps['/capsubot/state']['gap_count'] == 1
    assert gaps['/capsubot/state']['largest_gap_s'] == pytest.approx(0.011)
    assert gaps['/capsubot/tracking']['missing'] == 3  # 4 ms period: stamps 200, 204 and 208 are gone
    text = health_text(health)
    assert '/capsubot/state: dropped 10 (missed_in_dds 10)' in text
    assert '1 gap, 10 samples missing, the largest 11 ms' in text


def test_a_killed_recording_gets_its_drop_report_from_the_recorders_diagnostics(tmp_path, typestore):
    types = typestore.types
    with rosbag2.BagWriter(tmp_path / 'bag') as bag:
        bag.add_topic(rosbag2.TopicMetadata('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', []))
        for dropped in (0, 7):
            values = [types['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in (
                ('received', '100'), ('written', '100'), ('dropped', str(dropped)),
                ('/capsubot/state received', '100'), ('/capsubot/state written', '100'),
                ('/capsubot/state dropped', str(dropped)),
                *([('/capsubot/state dropped missed_in_dds', str(dropped))] if dropped else []))]
            status = types['diagnostic_msgs/msg/DiagnosticStatus'](
                level=1 if dropped else 0, name='capsubot_bag: recorder', message='', hardware_id='/recorder',
                values=values)
            array = types['diagnostic_msgs/msg/DiagnosticArray'](
                header=types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=1, nanosec=0),
                                                    frame_id=''), status=[status])
            bag.write('/diagnostics', bytes(typestore.serialize_cdr(array, 'diagnostic_msgs/msg/DiagnosticArray')),
                      10 ** 9 + dropped)
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    drops = recorder_drops(tmp_path / 'bag')
    assert drops['source'].startswith('last recorder status')
    assert drops['totals'] == {'received': 100, 'written': 100, 'dropped': 7}
    assert drops['topics'] == [{'topic': '/capsubot/state', 'received': 100, 'written': 100, 'dropped': 7,
                                'dropped_by_reason': {'missed_in_dds': 7}, 'best_effort': False}]
