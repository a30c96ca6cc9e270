"""Fixtures of the cross-package tests."""
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from support.ros_client import TestClient  # noqa: E402


@pytest.fixture
def ros_client():
    """An rclpy node in the test process (see support/ros_client.py)."""
    client = TestClient()
    yield client
    client.close()

