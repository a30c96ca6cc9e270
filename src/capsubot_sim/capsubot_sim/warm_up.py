"""Compile every model kernel the nodes use, so their first start does not (no rclpy).

Numba compiles a kernel on its first call (about 20 s for all of them on a
2-core machine) and caches the machine code (capsubot_sim.cache). Running
the code paths of the simulator and of a map build once, on tiny inputs,
fills that cache; later processes load it in about a second.
"""
from __future__ import annotations

import time

from capsubot_sim.model import ModelParams, steady_state, steady_state_grid
from capsubot_sim.simulator import ScheduleRequest, Simulator


def warm_up() -> float:
    """Run each kernel once (compiling it, or loading it from the cache); the seconds it took."""
    started = time.perf_counter()
    params = ModelParams()
    steady_state(params, period=0.08, duty=0.3)
    steady_state_grid(params, [0.05, 0.08], [0.3, 0.7])
    simulator = Simulator(params, seed=0)
    step = simulator.supply.step
    voltages = [12.0] * 30 + [0.0] * 50
    simulator.submit(ScheduleRequest(start_ns=0, step=step, voltages=voltages, sequence=1))
    simulator.advance(200_000_000)
    simulator.submit(ScheduleRequest(start_ns=simulator.time_ns, step=step, voltages=[],
                                     output_enabled=False, sequence=2))
    simulator.advance(300_000_000)
    return time.perf_counter() - started
