"""The controller's events in lockstep: control steps on the period's multiples, commands at
the instants their publisher's progress gives, schedules at their start, in time order."""
import pytest

from capsubot_controller.lockstep_events import COMMAND, SCHEDULE, TICK, LockstepEvents

MS = 1_000_000


def test_steps_fall_on_multiples_of_the_period_from_the_start():
    events = LockstepEvents(50 * MS)
    events.start(120 * MS)
    assert [(kind, at) for kind, at, _ in events.due(260 * MS, lambda s: None)] == [
        (TICK, 150 * MS), (TICK, 200 * MS), (TICK, 250 * MS)]
    assert events.done_ns == 260 * MS
    assert list(events.due(260 * MS, lambda s: None)) == []  # nothing twice


def test_commands_come_at_their_instants_and_schedules_at_their_start_before_a_step_there():
    events = LockstepEvents(50 * MS)
    events.start(0)
    sent = {1: 70 * MS, 2: 100 * MS}
    events.command(1, 'first')
    events.command(2, 'second')
    events.schedule(100 * MS, 'schedule')
    due = [(kind, at, message) for kind, at, message in events.due(120 * MS, sent.get)]
    assert due == [(TICK, 0, None), (TICK, 50 * MS, None), (COMMAND, 70 * MS, 'first'),
                   (SCHEDULE, 100 * MS, 'schedule'), (COMMAND, 100 * MS, 'second'),
                   (TICK, 100 * MS, None)]


def test_a_command_beyond_the_horizon_waits_and_one_without_progress_is_taken_now():
    events = LockstepEvents(50 * MS)
    events.start(0)
    events.command(1, 'later')
    assert [kind for kind, _, _ in events.due(40 * MS, {1: 60 * MS}.get)] == [TICK]
    assert [(kind, at) for kind, at, _ in events.due(60 * MS, {1: 60 * MS}.get)] == [
        (TICK, 50 * MS), (COMMAND, 60 * MS)]
    events.command(2, 'unreported')
    assert [(kind, at) for kind, at, _ in events.due(80 * MS, lambda s: None)] == [(COMMAND, 80 * MS)]
    events.command(3, 'late')  # sent before what was already done: at once
    assert [(kind, at) for kind, at, _ in events.due(90 * MS, {3: 10 * MS}.get)] == [(COMMAND, 80 * MS)]


def test_a_new_period_applies_from_the_next_multiple():
    events = LockstepEvents(50 * MS)
    events.start(0)
    list(events.due(60 * MS, lambda s: None))
    events.set_tick(20 * MS)
    assert [at for _, at, _ in events.due(100 * MS, lambda s: None)] == [80 * MS, 100 * MS]
    with pytest.raises(ValueError, match='>= 1 ns'):
        events.set_tick(0)
