"""A small hand-made velocity map shared by the controller's unit tests.

Grid: step 10 ms, periods 20..50 ms (2..5 steps), i.e. 10 points. The
values are chosen by hand (antisymmetric in k <-> n - k like the physics,
paper eq. 9) so that every rule of the choice can be exercised:

    index (n, k)  V (m/s)   J/m   converged
    0     (2, 1)   0.0      inf   yes
    1     (3, 1)  +0.0100   5     yes
    2     (3, 2)  -0.0100   5     yes
    3     (4, 1)  +0.0200   4     yes
    4     (4, 2)   0.0      inf   yes
    5     (4, 3)  -0.0200   4     yes
    6     (5, 1)  +0.0102   3     yes
    7     (5, 2)  +0.0300   6     yes   fastest |V|: fixed period = 50 ms
    8     (5, 3)  -0.0500   6     NO    (must never be chosen)
    9     (5, 4)  -0.0102   3     yes
"""
from __future__ import annotations

import numpy as np

from capsubot_controller.velocity_map import MapGrid, VelocityMap
from capsubot_sim.model import ModelParams

SMALL_GRID = MapGrid(period_min=0.02, period_max=0.05, step=0.01)
VELOCITY = [0.0, 0.0100, -0.0100, 0.0200, 0.0, -0.0200, 0.0102, 0.0300, -0.0500, -0.0102]
ENERGY = [np.inf, 5, 5, 4, np.inf, 4, 3, 6, 6, 3]
CONVERGED = [True] * 8 + [False, True]


def small_map(velocity=VELOCITY, energy=ENERGY, converged=CONVERGED,
              params: ModelParams | None = None, amplitude: float = 12.0) -> VelocityMap:
    """The hand-made map above (or with other values on the same grid)."""
    period_steps, on_steps = SMALL_GRID.points()
    arrays = {
        'period_steps': period_steps,
        'on_steps': on_steps,
        'period': period_steps * SMALL_GRID.step,
        'duty': on_steps / period_steps,
        'velocity': np.array(velocity, dtype=float),
        'converged': np.array(converged, dtype=bool),
        'periods_to_converge': np.full(SMALL_GRID.size, 7, dtype=np.int64),
        'residual': np.full(SMALL_GRID.size, 1e-12),
        'energy_per_metre': np.array(energy, dtype=float),
    }
    return VelocityMap(grid=SMALL_GRID, params=params or ModelParams(), amplitude=amplitude,
                       arrays=arrays, code_version='test',
                       created='2024-01-01T00:00:00+00:00')
