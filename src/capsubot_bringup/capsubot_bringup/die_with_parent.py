"""Exec a command that receives SIGTERM when its parent dies (Linux PR_SET_PDEATHSIG).

    python -S die_with_parent.py PARENT_PID COMMAND [ARGS...]

`capsubot up` starts every node through this: the children are in their own
sessions (a Ctrl-C in the terminal reaches only `capsubot up`, which stops
them in a safe order), so without it a SIGKILLed `capsubot up` would leave
them running. The death signal survives exec; if the parent is already gone
when it is set, the command is not started. Plain standard library, no
imports of the suite, so it starts in milliseconds.
"""
import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def main(argv: list[str]) -> int:
    if len(argv) < 3 or not argv[1].isdigit():
        sys.stderr.write('usage: die_with_parent.py PARENT_PID COMMAND [ARGS...]\n')
        return 2
    parent, command = int(argv[1]), argv[2:]
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        sys.stderr.write(f'die_with_parent: prctl failed: {os.strerror(ctypes.get_errno())}\n')
        return 1
    if os.getppid() != parent:  # the parent died before the death signal was armed
        return 1
    try:
        os.execv(command[0], command)
    except OSError as error:
        sys.stderr.write(f'die_with_parent: cannot run {command[0]}: {error.strerror}\n')
        return 127
    return 0  # not reached


if __name__ == '__main__':
    sys.exit(main(sys.argv))
