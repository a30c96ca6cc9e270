"""Compile every model kernel the nodes use, so their first start does not (no rclpy).

Numba compiles a kernel on its first call (tens of seconds for all of them on
a 2-core machine) and caches the machine code (capsubot_common.cache). This runs
`capsubot_sim.model.warm_up()` (every kernel entry point of both engines, the
closed form and the integrator of the extended model) and the simulator's
own path once, on tiny inputs; later processes load the cache in about a
second.
"""
from __future__ import annotations

import time

from capsubot_sim.model import ModelParams
from capsubot_sim.model import warm_up as warm_up_model
from capsubot_sim.simulator import ScheduleRequest, Simulator


def warm_up() -> float:
    """Run each kernel once (compiling it, or loading it from the cache); the seconds it took."""
    started = time.perf_counter()
    warm_up_model()
    simulator = Simulator(ModelParams(), seed=0)
    step = simulator.supply.step
    voltages = [12.0] * 30 + [0.0] * 50
    simulator.submit(ScheduleRequest(start_ns=0, step=step, voltages=voltages, sequence=1))
    simulator.advance(200_000_000)
    simulator.submit(ScheduleRequest(start_ns=simulator.time_ns, step=step, voltages=[],
                                     output_enabled=False, sequence=2))
    simulator.advance(300_000_000)
    return time.perf_counter() - started
