"""Session-wide test environment: DDS on loopback, one ROS domain per run (and per worker)."""
import os
import subprocess

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'CAPSUBOT_TEST_DOMAIN_SET' not in os.environ:
    # A domain of its own for every pytest run, so parallel runs on one
    # machine never see each other's nodes (Fast DDS allows 0..232).
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 200)
    os.environ['CAPSUBOT_TEST_DOMAIN_SET'] = '1'
if 'PYTEST_XDIST_WORKER' in os.environ:
    # pytest-xdist worker gwK (scripts/test.sh): the run's domain plus K + 1, so the
    # workers of one run never see each other's nodes either.
    _worker = int(os.environ['PYTEST_XDIST_WORKER'].lstrip('gw') or 0)
    os.environ['ROS_DOMAIN_ID'] = str(1 + (int(os.environ['ROS_DOMAIN_ID']) + _worker) % 230)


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
