"""Stop signals at the very end of a node process (no rclpy import).

CPython resets every signal that has a Python handler to its default action
while the interpreter finalizes (after `main` returned). A second Ctrl-C
arriving then -- `ros2 launch` sends its own SIGINT right after the
terminal's -- would kill a process that had already shut down cleanly, with
exit code -2. Ignored signals are left as they are, so a node calls
`ignore_stop_signals()` once its orderly shutdown is done.

The middleware's own teardown that follows (destroying the node, shutting
rclpy down) runs inside `limited_teardown()`, so a stopped process ends even
if that teardown blocks.
"""
from __future__ import annotations

import contextlib
import faulthandler
import signal
from typing import Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def ignore_stop_signals() -> None:
    """Ignore SIGINT, SIGTERM and SIGHUP from now on (the process is about to exit)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


TEARDOWN_LIMIT_S = 2.5  # s: destroying a node and shutting rclpy down takes well under 0.5 s
STDERR_FD = 2  # the process's own stderr, whatever sys.stderr was replaced by


@contextlib.contextmanager
def limited_teardown(limit_s: float = TEARDOWN_LIMIT_S) -> Iterator[None]:
    """End the process (exit code 1, every thread's traceback on stderr) if the block takes
    longer than `limit_s` seconds.

    For the middleware teardown at the very end of a process, once the orderly part is done
    (output off, last messages acknowledged, bag closed): a node that has stopped must not
    stay alive because destroying its DDS participant blocks, e.g. on shared memory that a
    SIGKILLed peer left locked. faulthandler's watchdog is a C thread that needs no GIL, so
    it fires even while rclpy blocks in C code.
    """
    faulthandler.dump_traceback_later(limit_s, exit=True, file=STDERR_FD)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
