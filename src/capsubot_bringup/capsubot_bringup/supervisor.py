"""Run several processes, prefix their output by name, stop them in order.

Plain subprocess handling with no ROS imports: `capsubot up` uses it for the
node processes. Each child gets its own session, so a Ctrl-C in the
terminal reaches only the supervisor, which then stops the children in the
order it chooses (the driver's output must go off before the recorder
closes the bag). Each child also gets SIGTERM from the kernel when the
supervisor dies (die_with_parent.py, PR_SET_PDEATHSIG), so a SIGKILLed
supervisor leaves no node behind. Output that cannot be written (the
terminal was closed: SIGHUP) is dropped, and the children's output is still
drained so they never block on a full pipe.
"""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

DIE_WITH_PARENT = pathlib.Path(__file__).resolve().with_name('die_with_parent.py')
COLOURS = ('\033[36m', '\033[33m', '\033[35m', '\033[32m', '\033[34m', '\033[31m')
RESET = '\033[0m'


@dataclass
class ChildExit:
    """A child that ended while it should have been running."""

    name: str
    returncode: int


def write_safely(sink: TextIO, text: str) -> bool:
    """Write and flush; False (text dropped) when the sink is gone, e.g. a closed terminal."""
    try:
        sink.write(text)
        sink.flush()
        return True
    except (OSError, ValueError):
        return False


class ManagedProcess:
    """One child process whose output lines are echoed as `[name] line`."""

    def __init__(self, name: str, command: Sequence[str], env: dict[str, str],
                 sink: TextIO, colour: str = ''):
        self.name = name
        self.command = list(command)
        self.env = env
        self.sink = sink
        self.colour = colour
        self.process: subprocess.Popen | None = None
        self.stopping = False
        self._pump: threading.Thread | None = None
        self._sink_lock = threading.Lock()
        self.lines: list[str] = []
        self.last_output = time.monotonic()  # when it last printed a line (or started)

    def start(self) -> None:
        """Start in a session of its own, armed to get SIGTERM when this process dies."""
        self.last_output = time.monotonic()
        wrapped = [sys.executable, '-S', str(DIE_WITH_PARENT), str(os.getpid()), *self.command]
        self.process = subprocess.Popen(
            wrapped, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True, bufsize=1, text=True,
            errors='replace')
        self._pump = threading.Thread(target=self._echo, name=f'echo-{self.name}', daemon=True)
        self._pump.start()

    def _echo(self) -> None:
        assert self.process is not None and self.process.stdout is not None
        prefix = f'{self.colour}[{self.name}]{RESET if self.colour else ""} '
        for line in self.process.stdout:
            self.lines.append(line.rstrip('\n'))
            self.last_output = time.monotonic()
            with self._sink_lock:
                write_safely(self.sink, prefix + line)

    def cpu_seconds(self) -> float:
        """CPU time (s) used so far by the process and its live descendants (0 when gone)."""
        import psutil
        try:
            root = psutil.Process(self.process.pid)
            processes = [root, *root.children(recursive=True)]
        except (psutil.NoSuchProcess, AttributeError):
            return 0.0
        total = 0.0
        for process in processes:
            try:
                times = process.cpu_times()
            except psutil.NoSuchProcess:
                continue
            total += times.user + times.system
        return total

    @property
    def returncode(self) -> int | None:
        return None if self.process is None else self.process.poll()

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def signal(self, sig: int) -> None:
        if self.running:
            self.process.send_signal(sig)

    def begin_stop(self) -> None:
        """Send SIGINT and return at once (`stop` waits and escalates)."""
        if not self.stopping:
            self.stopping = True
            self.signal(signal.SIGINT)

    def stop(self, timeout: float) -> int | None:
        """SIGINT (unless begin_stop sent it), then SIGTERM and SIGKILL if it does not end in
        `timeout` s."""
        steps = [(None if self.stopping else signal.SIGINT, timeout),
                 (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)]
        self.stopping = True
        for sig, wait_s in steps:
            if not self.running:
                break
            if sig is not None:
                self.process.send_signal(sig)
            try:
                self.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        if self._pump:
            self._pump.join(timeout=2.0)
        return self.returncode


class Supervisor:
    """Starts children in order, watches them, stops them in a given order."""

    def __init__(self, sink: TextIO = sys.stdout, colour: bool | None = None):
        self.sink = sink
        try:
            self.colour = sink.isatty() if colour is None else colour
        except (OSError, ValueError):
            self.colour = False
        self.children: list[ManagedProcess] = []

    def start(self, name: str, command: Sequence[str], env: dict[str, str] | None = None
              ) -> ManagedProcess:
        colour = COLOURS[len(self.children) % len(COLOURS)] if self.colour else ''
        child = ManagedProcess(name, command, {**os.environ, **(env or {})}, self.sink, colour)
        child.start()
        self.children.append(child)
        return child

    def child(self, name: str) -> ManagedProcess:
        for child in self.children:
            if child.name == name:
                return child
        raise KeyError(name)

    def first_unexpected_exit(self) -> ChildExit | None:
        """A child that ended on its own (not asked to stop), if any."""
        for child in self.children:
            code = child.returncode
            if code is not None and not child.stopping:
                return ChildExit(child.name, code)
        return None

    def watch(self, should_stop: Callable[[], bool], interval: float = 0.1) -> ChildExit | None:
        """Block until `should_stop()` or a child dies; return the dead child, if any."""
        while not should_stop():
            dead = self.first_unexpected_exit()
            if dead:
                return dead
            time.sleep(interval)
        return None

    def begin_stop(self, names: Sequence[str]) -> None:
        """SIGINT to the named children at once, without waiting (then `stop` them)."""
        for child in self.children:
            if child.name in names:
                child.begin_stop()

    def stop(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, int | None]:
        """Stop the named children, one after the other; return their exit codes."""
        codes = {}
        for name in names:
            try:
                child = self.child(name)
            except KeyError:
                continue
            codes[name] = child.stop(timeout)
        return codes

    def stop_all(self, order: Sequence[str], timeout: float = 10.0) -> dict[str, int | None]:
        """Stop the children not stopped yet, those named in `order` first; every exit code."""
        rest = [c.name for c in self.children if c.name not in order]
        self.stop([n for n in (*order, *rest)
                   if n in {c.name for c in self.children if not c.stopping}], timeout)
        return {c.name: c.returncode for c in self.children}
