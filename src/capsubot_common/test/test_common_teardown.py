"""limited_teardown: a process whose teardown blocks still ends, one that finishes is left alone."""
import subprocess
import sys
import time

PRELUDE = 'import ctypes, time\nfrom capsubot_common.signals import limited_teardown\n'


def run(body: str) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    result = subprocess.run([sys.executable, '-c', PRELUDE + body], capture_output=True,
                            text=True, timeout=30)
    return result, time.monotonic() - started


def test_a_teardown_blocked_in_c_code_holding_the_gil_ends_the_process_with_a_traceback():
    # ctypes.PyDLL keeps the GIL during the call, as a blocked middleware call may
    result, elapsed = run('with limited_teardown(0.5):\n'
                          '    ctypes.PyDLL(None).sleep(20)\n'
                          'print("not reached")\n')
    assert result.returncode == 1
    assert elapsed < 10.0
    assert 'not reached' not in result.stdout
    assert 'Timeout (0:00:00.500000)!' in result.stderr
    assert 'line 4' in result.stderr  # where it was blocked


def test_a_teardown_that_finishes_cancels_the_limit():
    result, _ = run('with limited_teardown(0.5):\n'
                    '    pass\n'
                    'time.sleep(1.5)\n'
                    'print("exited normally")\n')
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'exited normally'
    assert result.stderr == ''
