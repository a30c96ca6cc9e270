"""Sweep plans: value lists, duty and period sweeps, bad input."""
import pytest

from capsubot_calibration import sweep


def test_ranges_include_the_stop_value():
    assert sweep.parse_values('0.1:0.9:0.05', '--duties') == pytest.approx(
        [0.1 + 0.05 * i for i in range(17)])
    assert sweep.parse_values('0.2, 0.3,0.5', '--duties') == [0.2, 0.3, 0.5]


@pytest.mark.parametrize('spec', ['', '0.1:0.9', '0.9:0.1:0.1', '0.1:0.2:0', 'a,b'])
def test_bad_value_lists_name_the_option(spec):
    with pytest.raises(ValueError, match='--duties'):
        sweep.parse_values(spec, '--duties')


def test_duty_and_period_sweeps():
    points = sweep.plan(amplitude=12.0, dwell=5.0, period=0.1, duties=[0.2, 0.4])
    assert [(p.period, p.duty, p.amplitude, p.dwell) for p in points] == [(0.1, 0.2, 12.0, 5.0),
                                                                         (0.1, 0.4, 12.0, 5.0)]
    points = sweep.plan(amplitude=6.0, dwell=2.0, duty=0.3, periods=[0.05, 0.08])
    assert [p.period for p in points] == [0.05, 0.08] and {p.duty for p in points} == {0.3}
    assert sweep.total_time(points) == 4.0


@pytest.mark.parametrize('options, match', [
    ({'amplitude': 0.0, 'dwell': 1.0, 'period': 0.1, 'duties': [0.5]}, 'amplitude'),
    ({'amplitude': 5.0, 'dwell': 0.0, 'period': 0.1, 'duties': [0.5]}, 'dwell'),
    ({'amplitude': 5.0, 'dwell': 1.0, 'period': 0.1, 'duties': [1.0]}, 'duty'),
    ({'amplitude': 5.0, 'dwell': 1.0, 'duty': 0.5, 'periods': [-0.1]}, 'period'),
    ({'amplitude': 5.0, 'dwell': 1.0, 'period': 0.1, 'periods': [0.1]}, 'either'),
])
def test_bad_plans_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        sweep.plan(**options)
