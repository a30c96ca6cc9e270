"""What the recording knows about its own losses: schedules and commands dropped on purpose by
the synthetic recorder (tests/support/bags/synthetic.py) are found by their numbers, the
stretches they bound are cut and marked, never merged, and no fit runs across them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capsubot_bag import rosbag2
from capsubot_bag.analysis.gaps import sequence_gaps
from capsubot_bag.analysis.loading import Command, Recording, load_recording
from capsubot_bag.analysis.report import analyze_bag
from capsubot_bag.analysis.stretches import split_stretches
from capsubot_bag.analysis.tracking import command_tracking_report

from .test_bag_analysis import capsubot

DUTIES = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)


def _duty_rows(report):
    return [(row['stretch'], row['duty'], row['damaged']) for row in report['stretches'] if row['driving']]


def test_gaps_are_located_by_their_numbers_with_one_or_several_publishers():
    [gap] = sequence_gaps('/t', [(1.0, 4), (2.0, 5), (3.0, 8), (4.0, 9)])
    assert (gap.after_s, gap.before_s, gap.missing, gap.numbers()) == (2.0, 3.0, 2, '6-7')
    # 6 (stamped 3.0) was recorded after 8: re-sent after a loss, it fills its place
    [gap] = sequence_gaps('/t', [(1.0, 4), (2.0, 5), (5.0, 8), (3.0, 6), (6.0, 9)])
    assert (gap.after_s, gap.before_s, gap.numbers()) == (3.0, 5.0, '7')
    assert sequence_gaps('/t', [(1.0, 0), (2.0, 0)]) == [], 'no numbers: nothing located'
    # two publishers interleaved (numbers repeat): each number extends its run, as the recorder counts
    gaps = sequence_gaps('/t', [(1.0, 100), (1.1, 1), (2.0, 101), (2.1, 3), (3.0, 103), (3.1, 4)])
    assert [(g.after_s, g.before_s, g.numbers()) for g in gaps] == [(1.1, 2.1, '2'), (2.0, 3.0, '102')]
    from capsubot_bag.recording import PublisherSequences
    counted = PublisherSequences()
    assert sum(counted.missed(n) for n in (100, 1, 101, 3, 103, 4)) == sum(g.missing for g in gaps)


def test_a_lost_schedule_damages_the_stretch_it_ended_and_nothing_is_merged(tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(duties=DUTIES, dwell=1.0)
    sweep.write(tmp_path / 'bag', dropped_schedules={4})  # duty 0.5 never reached the recorder
    report = analyze_bag(tmp_path / 'bag', tmp_path / 'out', settle=0.2, plots=False, model=False)
    rows = _duty_rows(report)
    assert [duty for _, duty, _ in rows] == [0.2, 0.3, 0.4, 0.6, 0.7, 0.8], 'no stretch claims duty 0.5'
    [(number, duty, reason)] = [row for row in rows if row[2]]
    assert duty == 0.4 and 'schedule 4 missing' in reason
    damaged = report['stretches'][number]
    assert damaged['velocity_m_s'] is None, 'a damaged stretch is never measured (JSON: null)'
    assert report['damaged_stretches'] == [{'stretch': number, 'start_s': damaged['start_s'],
                                            'end_s': damaged['end_s'], 'reason': reason}]
    assert report['fits_refused'] and report['sweeps'][0]['fit'] is None
    assert report['gaps']['/capsubot/schedule'][0]['numbers'] == '4'
    assert report['stretches'][number + 1]['sequences'] == '5'

    skipped = analyze_bag(tmp_path / 'bag', tmp_path / 'out', settle=0.2, plots=False, model=False,
                          skip_damaged=True)
    [sweep_result] = skipped['sweeps']
    assert [p['x'] for p in sweep_result['points']] == [0.2, 0.3, 0.6, 0.7, 0.8]
    assert sweep_result['fit'] is not None and not skipped['fits_refused']


def test_equal_schedules_around_a_lost_one_stay_apart(tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(duties=(0.3, 0.5, 0.3, 0.6), dwell=1.0)
    sweep.write(tmp_path / 'bag', dropped_schedules={2})
    stretches = split_stretches(load_recording(tmp_path / 'bag'), settle=0.2)
    first, second = [s for s in stretches if s.driving][:2]
    assert (first.command.duty, second.command.duty) == (0.3, 0.3)
    assert first.damaged and first.estimate is None
    assert not second.damaged and second.estimate.velocity == pytest.approx(sweep.velocity(0.3), abs=2e-4)


def test_lost_schedules_no_number_locates_damage_the_end(tmp_path, synthetic_sweep):
    synthetic_sweep(duties=DUTIES, dwell=1.0).write(tmp_path / 'bag', reported_extra=1)
    stretches = split_stretches(load_recording(tmp_path / 'bag'))
    assert [s.index for s in stretches if s.damaged] == [stretches[-1].index]
    assert 'no number locates' in stretches[-1].damaged


def test_lost_pwm_commands_are_flagged_where_the_schedule_says_what_ran(tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(duties=DUTIES, dwell=1.0)
    sweep.write(tmp_path / 'bag', pwm_rate=10.0, dropped_commands={23, 24, 25})  # in the third point
    report = analyze_bag(tmp_path / 'bag', tmp_path / 'out', settle=0.2, plots=False, model=False)
    flagged = [row for row in report['stretches'] if row['flags']]
    assert [row['duty'] for row in flagged] == [0.4]
    assert '3 PWM command(s)' in flagged[0]['flags'] and not flagged[0]['damaged']
    assert math.isfinite(flagged[0]['velocity_m_s']) and not report['fits_refused']
    assert report['gaps']['/capsubot/pwm'][0]['numbers'] == '23-25'


def test_a_latch_in_supply_state_cuts_the_stretch_where_the_output_went_off(tmp_path, synthetic_sweep):
    sweep = synthetic_sweep(duties=DUTIES, dwell=1.0)
    sweep.write(tmp_path / 'bag', latch_at=1002.5)  # half-way through the third point
    stretches = split_stretches(load_recording(tmp_path / 'bag'), settle=0.2)
    driving = [s for s in stretches if s.driving]
    assert [s.command.duty for s in driving] == [0.2, 0.3, 0.4]
    last = driving[-1]
    assert last.end == pytest.approx(1002.5, abs=0.01) and last.ended_by == 'output off (watchdog)'
    assert last.estimate.velocity == pytest.approx(sweep.velocity(0.4), abs=3e-4)


def test_the_driver_leaving_its_active_state_ends_a_stretch_without_an_off_schedule():
    from capsubot_bag.analysis.loading import OutputEvent
    time = np.arange(0.0, 5.0, 0.01)
    recording = Recording(time, 0.01 * time, 0.01 * time, [Command(0.0, 0.1, 0.5, 12.0, True, 1, 'command')],
                          output_events=[OutputEvent(3.0, 'driver fault: latched: link lost')])
    [stretch] = split_stretches(recording)
    assert (stretch.end, stretch.ended_by) == (3.0, 'output off (driver fault: latched: link lost)')


def test_analyze_refuses_a_damaged_recording_naming_the_stretches(tmp_path, synthetic_sweep, capsys):
    synthetic_sweep(duties=DUTIES, dwell=1.0).write(tmp_path / 'bag', dropped_schedules={4})
    argv = ['analyze', str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--no-plots', '--no-model',
            '--settle', '0.2']
    assert capsubot(argv) == 1
    captured = capsys.readouterr()
    assert 'the recording is damaged: stretch 2 ' in captured.err, 'stretch 2 is duty 0.4'
    assert 'stretch 2 (' in captured.out and 'DAMAGED' in captured.out and 'schedule 4 missing' in captured.out
    assert capsubot([*argv, '--skip-damaged', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['sweeps'][0]['fit'] is not None and report['damaged_stretches'][0]['stretch'] == 2


def test_a_bag_still_being_recorded_is_refused(tmp_path, synthetic_sweep, capsys):
    synthetic_sweep(duties=DUTIES, dwell=0.5).write(tmp_path / 'closed')
    writer = rosbag2.BagWriter(tmp_path / 'open').open()
    try:
        writer.add_topic(rosbag2.TopicMetadata('/capsubot/tracking', 'capsubot_msgs/msg/Tracking', []))
        for message in rosbag2.read_messages(tmp_path / 'closed', ['/capsubot/tracking']):
            writer.write(message.topic, message.data, message.log_time)
        writer.flush()
        assert capsubot(['analyze', str(tmp_path / 'open'), '--no-plots']) == 1
        assert 'still being recorded' in capsys.readouterr().err
    finally:
        writer.close()


def _velocity_recording(gaps=()):
    """+0.01 m/s from 0 to 4 s, 0 to 6 s; commands every 0.1 s, numbered; schedules at each change."""
    time = np.arange(0.0, 6.0, 0.005)
    housing = np.where(time < 4.0, 0.01 * time, 0.04)
    commands = [(round(0.1 * k, 3), 0.01 if k < 40 else 0.0, k + 1) for k in range(60)]
    commands = [c for c in commands if c[2] not in set(gaps)]
    schedules = [Command(0.01, 0.05, 0.5, 12.0, True, 1, 'command'), Command(4.01, 0.05, 0.5, 0.0, False, 2, 'stop')]
    return Recording(time, housing, housing, schedules, velocity_commands=commands, velocity_topic='/cmd_vel',
                     gaps={'/cmd_vel': sequence_gaps('/cmd_vel', [(t, n) for t, _, n in commands])})


def test_a_command_gap_cuts_the_velocity_stretch_and_the_parts_stay_apart():
    whole = [s for s in split_stretches(_velocity_recording(), settle=0.5) if s.driving]
    assert [(s.start, s.end, s.ended_by) for s in whole] == [(0.0, 4.0, 'next command')]
    cut = [s for s in split_stretches(_velocity_recording(gaps=range(15, 20)), settle=0.5)
           if not math.isnan(s.commanded)]
    assert [(s.start, s.end, s.commanded) for s in cut][:2] == [(0.0, 1.3, 0.01), (1.9, 4.0, 0.01)]
    assert 'command gap' in cut[0].ended_by and 'after a command gap' in cut[1].flags[0]
    assert not any(s.damaged for s in cut)
    assert cut[1].estimate.velocity == pytest.approx(0.01, rel=1e-6)
    assert cut[1].estimate.periods > 0, 'measured over whole periods of the schedule in effect'


def test_the_demo_table_and_analyze_measure_a_bag_alike(tmp_path, typestore):
    types = typestore.types
    with rosbag2.BagWriter(tmp_path / 'bag') as bag:
        for topic, kind in (('/cmd_vel', 'geometry_msgs/msg/Twist'),
                            ('/capsubot/tracking', 'capsubot_msgs/msg/Tracking'),
                            ('/capsubot/schedule', 'capsubot_msgs/msg/VoltageSchedule')):
            bag.add_topic(rosbag2.TopicMetadata(topic, kind, []))
        for k in range(80):
            t, value = 0.1 * k, (0.02 if k < 40 else -0.01)
            twist = types['geometry_msgs/msg/Twist'](linear=types['geometry_msgs/msg/Vector3'](x=value, y=0.0, z=0.0),
                                                     angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0))
            bag.write('/cmd_vel', bytes(typestore.serialize_cdr(twist, 'geometry_msgs/msg/Twist')), int(t * 1e9),
                      sequence=k + 1)
        from .test_bag_analysis import _write_schedule
        for sequence, start in enumerate((0.02, 4.02), 1):
            _write_schedule(bag, types, typestore, start, True, 'command', sequence)
        position = 0.0
        for k in range(800):
            t = k * 0.01
            stamp = types['builtin_interfaces/msg/Time'](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            wobble = 1e-4 * math.sin(2 * math.pi * t / 0.002)
            message = types['capsubot_msgs/msg/Tracking'](
                header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), housing=position + wobble, core=0.0)
            bag.write('/capsubot/tracking', bytes(typestore.serialize_cdr(message, 'capsubot_msgs/msg/Tracking')),
                      int(t * 1e9))
            position += (0.02 if t < 4.0 else -0.01) * 0.01
    demo = command_tracking_report(tmp_path / 'bag', tmp_path / 'demo', settle=0.5, plots=False)
    analysis = analyze_bag(tmp_path / 'bag', tmp_path / 'out', settle=0.5, plots=False, model=False)
    measured = {row['stretch']: row['velocity_m_s'] for row in analysis['stretches']}
    assert [row['commanded_m_s'] for row in demo.rows] == [0.02, -0.01]
    for row in demo.rows:
        assert row['velocity_m_s'] == measured[row['stretch']], 'one measurement per bag'
        assert analysis['stretches'][row['stretch']]['commanded_m_s'] == row['commanded_m_s']


def test_the_schedule_that_ends_a_velocity_stretch_is_not_one_of_its_points():
    recording = _velocity_recording()
    recording.commands[1] = Command(3.98, 0.05, 0.5, 0.0, False, 2, 'stop')  # the stop before its status
    [moving] = [s for s in split_stretches(recording, settle=0.5) if s.commanded == 0.01]
    assert (moving.end, moving.ended_by) == (3.98, 'output off (stop)')
    assert moving.command is recording.commands[0] and moving.estimate.periods > 0 and not moving.flags
