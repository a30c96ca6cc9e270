"""Fixtures of the cross-package tests."""
import pytest

from support.ros.client import TestClient


@pytest.fixture
def ros_client():
    """An rclpy node in the test process (see support/ros/client.py)."""
    client = TestClient()
    yield client
    client.close()

