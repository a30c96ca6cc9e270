"""Fixtures of capsubot_calibration's unit tests: synthetic bags (tests/support/bags/synthetic.py); the
identification's acceptance matrix (marker identification_matrix, minutes) runs only when selected."""
import pytest

from support.bags.synthetic import synthetic_sweep, typestore  # noqa: F401 (fixtures)

MATRIX = 'identification_matrix'


def pytest_collection_modifyitems(config, items):
    """Skip the identification_matrix tests unless `-m` names the marker (they take minutes)."""
    if MATRIX in (config.option.markexpr or ''):
        return
    skip = pytest.mark.skip(reason=f'the full acceptance matrix of the identification: run with -m {MATRIX}')
    for item in items:
        if item.get_closest_marker(MATRIX):
            item.add_marker(skip)
