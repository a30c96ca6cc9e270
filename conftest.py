"""Session-wide test environment: DDS on loopback, one ROS domain per run."""
import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'CAPSUBOT_TEST_DOMAIN_SET' not in os.environ:
    # A domain of its own for every pytest run, so parallel runs on one
    # machine never see each other's nodes (Fast DDS allows 0..232).
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 200)
    os.environ['CAPSUBOT_TEST_DOMAIN_SET'] = '1'


def pytest_collection_finish(session):
    """When tests that run `ros2` were collected, install the ROS 2 command-line tools for
    them while the tests before them run (tests/support/ros2cli.py); a failed install is
    reported by those tests."""
    import pathlib
    import sys
    if not any(item.get_closest_marker('ros2cli') for item in session.items):
        return
    tests = pathlib.Path(__file__).resolve().parent / 'tests'
    if str(tests) not in sys.path:
        sys.path.insert(0, str(tests))
    from support.ros2cli import install_in_background
    session.config._ros2cli_install = install_in_background()
