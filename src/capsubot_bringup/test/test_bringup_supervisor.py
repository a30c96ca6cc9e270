"""The process supervisor behind `capsubot up` (plain processes, no ROS)."""
import io
import signal
import sys
import time

from capsubot_bringup.supervisor import Supervisor

SLEEPER = [sys.executable, '-c',
           'import signal, sys, time\n'
           'signal.signal(signal.SIGINT, lambda *a: (print("got SIGINT", flush=True), sys.exit(0)))\n'
           'print("started", flush=True)\n'
           'time.sleep(60)']


def wait_until(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_output_is_prefixed_and_children_stop_in_the_given_order():
    sink = io.StringIO()
    supervisor = Supervisor(sink, colour=False)
    for name in ('first', 'second', 'third'):
        supervisor.start(name, SLEEPER)
    assert wait_until(lambda: sink.getvalue().count('started') == 3)
    order = []
    for child in supervisor.children:
        original = child.stop
        child.stop = (lambda timeout, c=child, o=original: (order.append(c.name), o(timeout))[1])
    assert supervisor.stop(['third']) == {'third': 0}
    assert supervisor.child('first').running and supervisor.child('second').running
    codes = supervisor.stop_all(['first'])
    assert order == ['third', 'first', 'second']
    assert codes == {'first': 0, 'second': 0, 'third': 0}
    assert '[first] started' in sink.getvalue()
    assert '[third] got SIGINT' in sink.getvalue()


def test_a_child_that_dies_is_reported_by_name_and_code():
    sink = io.StringIO()
    supervisor = Supervisor(sink, colour=False)
    supervisor.start('steady', SLEEPER)
    victim = supervisor.start('victim', SLEEPER)
    assert wait_until(lambda: sink.getvalue().count('started') == 2)
    victim.signal(signal.SIGKILL)
    dead = supervisor.watch(lambda: False)
    assert dead.name == 'victim' and dead.returncode == -signal.SIGKILL
    supervisor.stop_all([])
    assert supervisor.first_unexpected_exit() is None


def test_a_child_ignoring_sigint_is_escalated():
    stubborn = [sys.executable, '-c',
                'import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                'print("started", flush=True)\ntime.sleep(60)']
    sink = io.StringIO()
    supervisor = Supervisor(sink, colour=False)
    child = supervisor.start('stubborn', stubborn)
    assert wait_until(lambda: 'started' in sink.getvalue())
    assert child.stop(timeout=0.5) == -signal.SIGTERM


def test_children_get_sigterm_when_the_supervisor_is_killed(tmp_path):
    """A supervisor SIGKILLed leaves no child: the kernel sends them SIGTERM."""
    import os
    import subprocess
    pids = tmp_path / 'pids'
    script = (
        'import sys, time\n'
        'from capsubot_bringup.supervisor import Supervisor\n'
        'supervisor = Supervisor(open(sys.argv[2], "w"), colour=False)\n'
        'children = [supervisor.start(f"child{i}", sys.argv[3:]) for i in range(2)]\n'
        'open(sys.argv[1], "w").write(" ".join(str(c.process.pid) for c in children))\n'
        'time.sleep(60)\n')
    marker = tmp_path / 'terminated'
    child = [sys.executable, '-c',
             'import os, signal, sys, time\n'
             f'signal.signal(signal.SIGTERM, lambda *a: (open({str(marker)!r} + str(os.getpid()), "w"),'
             ' sys.exit(0)))\n'
             f'open({str(tmp_path)!r} + "/ready" + str(os.getpid()), "w").close()\n'
             'time.sleep(60)']
    parent = subprocess.Popen([sys.executable, '-c', script, str(pids), str(tmp_path / 'out'),
                               *child])
    assert wait_until(lambda: pids.exists() and pids.read_text().strip())
    children = [int(p) for p in pids.read_text().split()]
    assert wait_until(lambda: all((tmp_path / f'ready{pid}').exists() for pid in children), 30)
    parent.kill()
    parent.wait(timeout=5)

    def gone(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        # a zombie of the dead supervisor is reaped by init; check its state
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(') ')[1].startswith('Z')
    assert wait_until(lambda: all(gone(pid) for pid in children), timeout=5)
    assert all((tmp_path / f'terminated{pid}').exists() for pid in children)


def test_a_closed_output_does_not_stop_the_supervisor():
    class Gone(io.StringIO):
        def write(self, text):
            raise OSError(5, 'Input/output error')
    supervisor = Supervisor(Gone(), colour=False)
    child = supervisor.start('chatty', [sys.executable, '-c',
                                        'import time\nfor i in range(200): print(i, flush=True)\n'
                                        'time.sleep(60)'])
    assert wait_until(lambda: len(child.lines) == 200)
    assert child.stop(timeout=2.0) is not None
