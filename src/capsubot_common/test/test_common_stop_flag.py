"""StopFlag: a burst of stop signals ends a process's loop; set/wait behave as an Event's."""
import os
import signal
import subprocess
import sys
import threading
import time

from capsubot_common.signals import StopFlag

# The loop of a node: a handler sets the flag, the main thread polls it between work.
CHILD = r'''
import signal
from capsubot_common.signals import StopFlag, ignore_stop_signals
flag = StopFlag()
for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
    signal.signal(signum, lambda *_: flag.set())
print('ready', flush=True)
while not flag.is_set():
    sum(range(1000))
ignore_stop_signals()  # as every node does once it has stopped
print('stopped', flush=True)
'''


def test_a_burst_of_stop_signals_ends_the_loop_every_time():
    # With threading.Event in place of StopFlag, 4 of 30 such children hung for good: a
    # nested handler waited for the lock of Event.set that the outer handler held.
    burst = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP) * 70
    for _ in range(10):
        child = subprocess.Popen([sys.executable, '-c', CHILD], stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == 'ready'
            for signum in burst:
                try:
                    os.kill(child.pid, signum)
                except ProcessLookupError:
                    break
            assert child.wait(timeout=10) == 0
            assert child.stdout.read().strip() == 'stopped'
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()


def test_wait_returns_true_once_set_and_false_after_its_timeout():
    flag = StopFlag()
    started = time.monotonic()
    assert flag.wait(0.05) is False
    assert time.monotonic() - started >= 0.05
    threading.Timer(0.05, flag.set).start()
    assert flag.wait(5.0) is True
    assert flag.is_set() and flag.wait(0.0) is True
