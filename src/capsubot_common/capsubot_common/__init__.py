"""Shared by every capsubot node: parameter-file checks and `--help` (no rclpy import)."""
