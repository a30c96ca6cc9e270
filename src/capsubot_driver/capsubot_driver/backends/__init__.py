"""Output backends: who executes the schedules the driver emits (no rclpy).

- `SimBackend`: the schedule message itself is the output; the simulator
  node executes /capsubot/schedule. What the simulator reports back (its
  diagnostics: a schedule rejected, late) is fed in with `observe_simulator`,
  so a schedule the simulator refused is never reported as running.
- `ScpiBackend`: a programmable supply over SCPI runs each schedule as a
  list (see scpi/instrument_profiles.py); the schedule is still published for
  recording. The first connection is made by `start()` in the caller's
  thread, so a supply that cannot be reached or does not fit the limits
  fails the driver's configure; afterwards all instrument I/O happens on a
  worker thread of its own, so the ROS executor never blocks on it.

The node calls `apply(event)` (non-blocking), polls `status()` and calls
`close(timeout)` on the way out, which turns the output off.

Faults are counted in `status().fault_count`, with `fault_kind` saying what
happened: 'link' (connection lost, or replies later than the supervision
deadline), 'instrument' (the executor refused a command: SCPI error queue,
simulator rejection), 'protection' (the output went off, or on, without the
driver asking), 'supervision' (the driver itself did not run in time: the
output was read back, then turned off). The node decides what a fault means
for the lifecycle (core safety model: see driver_node.py).

The modules: `base` (the interface and BackendStatus), `sim` and `scpi`,
`supervision` (the supervision deadline) and `list_timing` (when lists are
loaded, triggered and re-armed; what counts as late).
"""
from .base import BackendStatus, OutputBackend
from .scpi import ScpiBackend
from .sim import SimBackend

__all__ = ['BackendStatus', 'OutputBackend', 'ScpiBackend', 'SimBackend']
