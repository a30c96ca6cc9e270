"""The driver's commands in lockstep: each at its stamp, in stamp order, the watchdog checked
at multiples of its period in between, nothing beyond the horizon."""
from capsubot_driver.lockstep_commands import COMMAND, WATCHDOG, LockstepCommands

MS = 1_000_000


def test_commands_at_their_stamps_and_checks_between_them():
    commands = LockstepCommands(20 * MS)
    commands.start(0)
    commands.command(45 * MS, 'b')
    commands.command(10 * MS, 'a')  # taken later, stamped earlier: still first
    due = [(kind, at, message) for kind, at, message in commands.due(60 * MS)]
    assert due == [(WATCHDOG, 0, None), (COMMAND, 10 * MS, 'a'), (WATCHDOG, 20 * MS, None),
                   (WATCHDOG, 40 * MS, None), (COMMAND, 45 * MS, 'b'), (WATCHDOG, 60 * MS, None)]
    assert commands.done_ns == 60 * MS


def test_nothing_beyond_the_horizon_and_a_late_command_at_once():
    commands = LockstepCommands(20 * MS)
    commands.start(100 * MS)
    commands.command(130 * MS, 'later')
    assert [at for _, at, _ in commands.due(125 * MS)] == [100 * MS, 120 * MS]
    commands.command(90 * MS, 'late')
    assert [(kind, at) for kind, at, _ in commands.due(131 * MS)] == [
        (COMMAND, 125 * MS), (COMMAND, 130 * MS)]
