"""Stop signals at the very end of a node process (no rclpy import).

CPython resets every signal that has a Python handler to its default action
while the interpreter finalizes (after `main` returned). A second Ctrl-C
arriving then -- `ros2 launch` sends its own SIGINT right after the
terminal's -- would kill a process that had already shut down cleanly, with
exit code -2. Ignored signals are left as they are, so a node calls
`ignore_stop_signals()` once its orderly shutdown is done.
"""
from __future__ import annotations

import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def ignore_stop_signals() -> None:
    """Ignore SIGINT, SIGTERM and SIGHUP from now on (the process is about to exit)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
