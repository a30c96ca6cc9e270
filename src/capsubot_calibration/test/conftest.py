"""Fixtures of capsubot_calibration's unit tests: synthetic bags (tests/support/bags/synthetic.py)."""
from support.bags.synthetic import synthetic_sweep, typestore  # noqa: F401 (fixtures)
