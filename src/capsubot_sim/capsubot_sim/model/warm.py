"""warm_up(): compile every numba kernel of the model now (or load it from numba's cache).

Each kernel is compiled on its first call (tens of seconds on a 2-core
machine) and cached on disk (cache=True; NUMBA_CACHE_DIR or next to the
sources). Calling warm_up() once, e.g. at set-up, fills the cache for every
entry point the package uses: propagation by forces and by voltages with and
without samples, steady states and grids, for both engines (closed form and
integrator), with and without stops, gap law and back-EMF.
"""
from __future__ import annotations

import numpy as np


def warm_up() -> None:
    """Run every kernel entry point once on a tiny problem (both engines)."""
    from capsubot_sim.model.dynamics import CapsuleState, propagate, propagate_piecewise, propagate_voltages
    from capsubot_sim.model.params import ModelParams
    from capsubot_sim.model.steady import steady_state, steady_state_grid, steady_state_piecewise

    ideal = ModelParams()
    extended = ModelParams(coil_time_constant=0.002, force_exponent=1.2, force_gradient=10.0)
    stops = ModelParams(stop_backward=0.004, stop_forward=0.004)
    gap = ModelParams(coil_time_constant=0.002, force_exponent=2.0, air_gap=0.01, stop_forward=0.006,
                      stop_backward=0.006, inductance_gap_share=0.5)
    times = np.array([0.0, 0.005, 0.01])
    propagate(ideal, CapsuleState(), ideal.F0, 0.01, times)
    propagate(ideal, CapsuleState(), ideal.F0, 0.01)
    propagate_piecewise(ideal, CapsuleState(), [ideal.F0, 0.0], [0.005, 0.005], times)
    steady_state_piecewise(ideal, [ideal.F0, 0.0], [0.02, 0.03], max_periods=5)
    for params in (ideal, extended, stops, gap):
        propagate_voltages(params, CapsuleState(), [12.0, 0.0], [0.005, 0.005], times)
        propagate_voltages(params, CapsuleState(), [12.0, 0.0], [0.005, 0.005])
        steady_state(params, 0.05, 0.3, max_periods=5, average_unconverged=True, average_blocks=2,
                     block_periods=2)
        steady_state_grid(params, np.array([0.05, 0.05]), np.array([0.3, 0.4]), max_periods=5,
                          average_unconverged=True, average_blocks=2, block_periods=2)
