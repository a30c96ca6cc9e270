"""Following the driver's verdict from a commander (capsubot_driver.verdict)."""
from types import SimpleNamespace as State

from capsubot_driver.verdict import VerdictFollower, rearm_command


def stamp(sec, nanosec=0):
    return State(sec=sec, nanosec=nanosec)


def state(kind='active', last=None, rejection='', stop_reason=''):
    return State(state=kind, last_command_stamp=last or stamp(0), last_rejection=rejection,
                 stop_reason=stop_reason, fault='')


def test_a_latch_loses_the_step_in_progress_and_names_the_re_arm_command():
    follower = VerdictFollower()
    follower.observe(state())
    assert follower.ready_problem() == ''
    follower.sent(stamp(1), 'point 1/3')
    assert follower.observe(state(last=stamp(1))) is None and follower.accepted == {'point 1/3'}
    follower.sent(stamp(2), 'point 2/3')
    loss = follower.observe(state('fault', stamp(2), 'driver_node is inactive', 'latched: watchdog'))
    assert loss.step == 'point 2/3' and 'not active (fault): latched: watchdog' in loss.reason
    assert loss.text().endswith('re-arm it with `capsubot driver activate`')
    assert follower.observe(state()) is loss, 'the first loss stays'


def test_only_the_tools_own_rejections_count_unless_told_otherwise():
    follower = VerdictFollower()
    follower.sent(stamp(5), 'point 1/1')
    assert follower.observe(state(last=stamp(4), rejection='period too long')) is None, "another's"
    loss = follower.observe(state(last=stamp(5), rejection='period too long'))
    assert loss.step == 'point 1/1' and 'rejected the command: period too long' in loss.reason
    assert 're-arm' not in loss.text()
    drive = VerdictFollower(any_rejection=True)
    drive.begin('stretch 1/2')
    assert drive.observe(state(last=stamp(9), rejection='duty out of range')).step == 'stretch 1/2'


def test_before_the_first_step_nothing_is_lost_and_readiness_says_why():
    follower = VerdictFollower()
    assert follower.ready_problem() == 'no supply_state from driver_node yet'
    assert follower.observe(state('inactive', stop_reason='deactivated')) is None
    assert follower.ready_problem() == 'driver_node is not active (inactive): deactivated'
    assert rearm_command('/rail1') == 'capsubot driver activate --namespace /rail1'
