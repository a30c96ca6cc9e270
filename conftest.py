"""Session-wide test environment: DDS on loopback, one ROS domain per run."""
import os
import subprocess

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'CAPSUBOT_TEST_DOMAIN_SET' not in os.environ:
    # A domain of its own for every pytest run, so parallel runs on one
    # machine never see each other's nodes (Fast DDS allows 0..232).
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 200)
    os.environ['CAPSUBOT_TEST_DOMAIN_SET'] = '1'


# Property tests (hypothesis) draw the same examples on every run, so a failure in CI is the
# one a developer gets locally; `--hypothesis-profile=explore` draws new ones each run.
def _register_hypothesis_profiles():
    from hypothesis import settings
    settings.register_profile('deterministic', derandomize=True)
    settings.register_profile('explore', derandomize=False)
    settings.load_profile('deterministic')


_register_hypothesis_profiles()


ROS2CLI_INSTALL = pytest.StashKey[subprocess.Popen | None]()
"""The background install of the ROS 2 command-line tools, kept for the session (config.stash)."""


def pytest_collection_finish(session):
    """When tests that run `ros2` were collected, install the ROS 2 command-line tools for
    them while the tests before them run (tests/support/ros/ros2cli.py); a failed install is
    reported by those tests."""
    if not any(item.get_closest_marker('ros2cli') for item in session.items):
        return
    from support.ros.ros2cli import install_in_background
    session.config.stash[ROS2CLI_INSTALL] = install_in_background()


# End-to-end tests depend on a 2-core machine keeping up with real or simulated time
# (closed-loop settling, DDS discovery, schedules reaching the simulator before their
# start). The modules whose tests may run once more if they fail say so themselves
# (`pytest.mark.flaky(reruns=1)` of pytest-rerunfailures in their `pytestmark`): those whose
# fixtures are all made afresh for each test, or are read-only shared resources (a map, the
# supply emulator); a test that shares a running suite with its module is not rerun, as the
# rerun would get the suite the failed attempt used. A rerun is reported ('R' in the
# progress line, 'N rerun' in the summary, and why the first attempt failed below), so a
# flaky test stays visible.
_RERUN_REASONS: list[tuple[str, list[str], str]] = []  # (test, error lines, printed output)


def pytest_runtest_logreport(report):
    """Keep why a rerun test failed its first attempt (pytest-rerunfailures shows only its name)."""
    if report.outcome != 'rerun':
        return
    crash = getattr(report.longrepr, 'reprcrash', None)
    message = crash.message if crash is not None else str(report.longrepr)
    _RERUN_REASONS.append((report.nodeid, message.splitlines()[:12], report.capstdout[-1500:]))


def pytest_terminal_summary(terminalreporter):
    """Print, for each rerun, the failed attempt's error and printed output."""
    if not _RERUN_REASONS:
        return
    terminalreporter.section('why the rerun tests failed their first attempt')
    for nodeid, message, stdout in _RERUN_REASONS:
        terminalreporter.write_line(f'{nodeid}:')
        for line in message:
            terminalreporter.write_line(f'    {line[:300]}')
        for line in stdout.splitlines():
            terminalreporter.write_line(f'    | {line[:300]}')
