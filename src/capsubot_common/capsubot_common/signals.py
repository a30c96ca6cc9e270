"""Stop signals at the very end of a node process (no rclpy import).

CPython resets every signal that has a Python handler to its default action
while the interpreter finalizes (after `main` returned). A second Ctrl-C
arriving then -- `ros2 launch` sends its own SIGINT right after the
terminal's -- would kill a process that had already shut down cleanly, with
exit code -2. Ignored signals are left as they are, so a node calls
`ignore_stop_signals()` once its orderly shutdown is done.

A handler only sets a `StopFlag` (no lock: see there); the node's loops poll it.
`StopSignals` installs such handlers for SIGINT, SIGTERM and SIGHUP (a closed terminal, or
the parent-death signal of a `capsubot up` child); capsubot_common.node_main.run_node
enters it before rclpy.init, in every node and tool.

The middleware's own teardown that follows (destroying the node, shutting
rclpy down) runs inside `limited_teardown()`, so a stopped process ends even
if that teardown blocks.
"""
from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import time
from collections.abc import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
STDERR_FD = 2  # the process's own stderr, whatever sys.stderr was replaced by


class StopFlag:
    """A stop request that a signal handler may set: `threading.Event` without its lock.

    A Python signal handler runs in the main thread between two bytecodes, so it can run in
    the middle of another handler. `Event.set()` takes a lock: a second signal arriving while
    the first handler is inside `set()` waits forever for a lock its own thread holds. Such
    bursts happen: when a parent dies, its child gets the parent-death signal again each
    time it is handed on to another exiting thread of the parent. Found so: a sim_node and a
    controller_node still running minutes after `capsubot up` was SIGKILLed, py-spy showing
    three nested handlers blocked in `Event.set`. Setting a bool takes no lock; `wait`
    polls it.
    """

    POLL_S = 0.01  # s between looks in wait()

    def __init__(self) -> None:
        self._requested = False

    def set(self) -> None:
        self._requested = True

    def is_set(self) -> bool:
        return self._requested

    def wait(self, timeout: float | None = None) -> bool:
        """Return True once set, False when `timeout` seconds passed first (None: no limit)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._requested:
            remaining = self.POLL_S if deadline is None else deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            time.sleep(min(self.POLL_S, remaining))
        return True


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP set `requested`, and only that, while the `with` block lasts.

    The first signal sets `requested`; later ones (a second Ctrl-C, a launcher's own SIGINT
    after the terminal's, SIGTERM after SIGINT) are counted in `received` and `on_repeat` is
    called, but nothing is interrupted: files are closed whole and the output goes off. At
    the end of the block the signals are ignored (the process is about to exit, see the
    module docstring), or, with `restore`, the handlers from before are put back (a tool run
    inside a longer process: `capsubot demo` drives in its own process). Enter it before
    rclpy.init (with rclpy's own signal handlers off), so a signal during start-up is no
    KeyboardInterrupt either. `on_repeat` runs inside the handler: it must not take a lock
    or write through a buffered stream (see write_to_stderr).
    """

    def __init__(self, on_repeat: Callable[[int], None] | None = None, restore: bool = False):
        self.requested = StopFlag()
        self.received: list[int] = []
        self._on_repeat = on_repeat
        self._restore = restore
        self._previous: dict = {}

    def _handle(self, signum, _frame) -> None:
        self.received.append(signum)
        if self.requested.is_set():
            if self._on_repeat is not None:
                self._on_repeat(signum)
            return
        self.requested.set()

    def __enter__(self) -> StopSignals:
        for signum in STOP_SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._restore:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)
        else:
            ignore_stop_signals()


def write_to_stderr(text: str) -> None:
    """Write `text` to the process's stderr with one system call: safe inside a signal
    handler, which may interrupt a `print` to the same buffered stream."""
    os.write(STDERR_FD, text.encode())


def ignore_stop_signals() -> None:
    """Ignore SIGINT, SIGTERM and SIGHUP from now on (the process is about to exit)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


TEARDOWN_LIMIT_S = 2.5  # s: destroying a node and shutting rclpy down takes well under 0.5 s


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
