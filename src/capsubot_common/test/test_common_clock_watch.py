"""ClockWatch: when a program on simulated time has lost its clock owner or its subscribers."""
import pytest

from capsubot_common.clock_watch import ClockWatch


class FakeWall:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_nothing_is_wrong_before_the_first_clock_and_while_it_ticks():
    wall = FakeWall()
    watch = ClockWatch(silence_s=3.0, wall_clock=wall)
    assert watch.problem(clock_publishers=0, subscribers=0, topic='/cmd_vel') == ''  # not yet
    watch.tick()
    for _ in range(10):
        wall.now += 1.0  # a paused owner still publishes its clock
        watch.tick()
        assert watch.problem(1, 1, '/cmd_vel') == ''


def test_a_silent_clock_counts_after_the_silence_in_wall_time():
    wall = FakeWall()
    watch = ClockWatch(silence_s=3.0, wall_clock=wall)
    watch.tick()
    wall.now += 2.9
    assert watch.problem(1, 1, '/cmd_vel') == ''
    wall.now += 0.2
    assert watch.problem(1, 1, '/cmd_vel').startswith('no /clock message for 3.1 s of wall time')


def test_a_clock_without_publisher_or_a_topic_without_subscribers_counts_at_once():
    watch = ClockWatch(wall_clock=FakeWall())
    watch.tick()
    assert watch.problem(1, 0, '/a/cmd_vel') == ''  # never had one: nothing left
    assert 'has no publisher any more' in watch.problem(0, 0, '/a/cmd_vel')
    watch.problem(1, 2, '/a/cmd_vel')
    assert watch.problem(1, 0, '/a/cmd_vel') == '/a/cmd_vel has no subscriber any more: the suite stopped'


def test_the_silence_must_be_positive():
    with pytest.raises(ValueError, match='silence_s'):
        ClockWatch(silence_s=0.0)
