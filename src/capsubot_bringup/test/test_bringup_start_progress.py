"""`capsubot up` waits for a starting node as long as it prints or computes."""
import sys
import time

from capsubot_bringup import up
from capsubot_bringup.supervisor import Supervisor


class FakeChild:
    def __init__(self):
        self.cpu = 0.0
        self.last_output = 0.0
        self.lines = ['[INFO] building the velocity map: 40 %']

    def cpu_seconds(self):
        return self.cpu


def test_a_node_that_computes_silently_is_waited_for():
    child = FakeChild()
    progress = up.StartProgress(child, now=0.0)
    for second in range(10, 300, 10):  # a long compile: no output, CPU busy
        child.cpu += 9.0
        report = progress.check(float(second))
        assert report != up.StartProgress.STALLED
    assert 'CPU' in report and '40 %' in report


def test_a_node_that_prints_progress_is_waited_for():
    child = FakeChild()
    progress = up.StartProgress(child, now=0.0)
    for second in range(10, 300, 10):
        child.last_output = float(second)
        assert progress.check(float(second)) != up.StartProgress.STALLED


def test_an_idle_silent_node_is_stalled_after_the_timeout():
    child = FakeChild()
    progress = up.StartProgress(child, now=0.0)
    reports = {second: progress.check(float(second)) for second in range(10, 120, 10)}
    assert reports[60] != up.StartProgress.STALLED
    assert reports[70] == up.StartProgress.STALLED


def test_cpu_seconds_count_the_children_of_a_node(tmp_path):
    # A node whose worker processes compute (the parallel map build) is working.
    burn = ('import multiprocessing, pathlib, sys, time\n'
            'def spin(marker, stop):\n'
            '    while time.process_time() < 1.0: pass\n'
            '    pathlib.Path(marker).touch()\n'
            '    while not pathlib.Path(stop).exists(): time.sleep(0.01)\n'
            'if __name__ == "__main__":\n'
            '    p = multiprocessing.Process(target=spin, args=sys.argv[1:]); p.start(); p.join()\n')
    script, marker, stop = tmp_path / 'burn.py', tmp_path / 'burned', tmp_path / 'stop'
    script.write_text(burn)
    supervisor = Supervisor(open(tmp_path / 'out.txt', 'w'), colour=False)
    child = supervisor.start('burn', [sys.executable, str(script), str(marker), str(stop)])
    deadline = time.monotonic() + 60
    while not marker.exists():
        assert time.monotonic() < deadline and child.running
        time.sleep(0.02)
    assert child.cpu_seconds() >= 1.0  # the worker's second of CPU, the parent idle
    stop.touch()
    child.process.wait(timeout=20)
    assert child.cpu_seconds() == 0.0
