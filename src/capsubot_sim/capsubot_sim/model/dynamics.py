"""Event-driven motion of the capsule under a piecewise-constant supply voltage (or solenoid force).

Where the force is a function of time alone (ModelParams.closed_form: no
coil lag, no force gradient or gap law) each mode (slide forward, slide
backward, stick, core resting on a stop) has a closed form between events,
and the events (slide to stick, reversal without sticking, stick to slip,
force switching, impacts on the end stops, release from a stop) are located
by root finding to machine precision (capsubot_sim.model._kernel). Otherwise
the compiled integrator of capsubot_sim.model._kernel solves the
electromechanical model with located events. This module validates input
and wraps the results.

propagate_voltages drives any model by the supply voltage; propagate and
propagate_piecewise drive a closed-form model by the force directly.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from capsubot_sim.model import _kernel
from capsubot_sim.model.params import ModelParams

# Sample offsets may overshoot the end by this much (relative) from rounding.
_END_RTOL = 1e-12


@dataclasses.dataclass(frozen=True)
class CapsuleState:
    """Mechanical state: housing position x (m) and velocity x_dot (m/s), core offset xi (m) and rate xi_dot (m/s).

    current: the coil current normalised to the nominal current (-); it only
    carries over between calls when the model has a coil time constant (with
    none the current follows the voltage at once).
    slip: the friction mode, +1 / -1 sliding forward / backward, 0 stuck. A
    state with x_dot != 0 slides in the direction of x_dot (slip must agree);
    with x_dot == 0 the mode of the motion that follows is decided by eq. (5)
    from the force, so slip = +1/-1 there only records a slip that just began.
    """

    x: float = 0.0
    x_dot: float = 0.0
    xi: float = 0.0
    xi_dot: float = 0.0
    slip: int = 0
    current: float = 0.0

    def __post_init__(self) -> None:
        for name in ('x', 'x_dot', 'xi', 'xi_dot', 'current'):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f'{name} must be a finite number, got {value!r}')
        if self.slip not in (-1, 0, 1):
            raise ValueError(f'slip must be -1, 0 or +1, got {self.slip!r}')
        if self.x_dot != 0.0 and self.slip != (1 if self.x_dot > 0.0 else -1):
            raise ValueError(f'slip must be the sign of x_dot ({self.x_dot!r}) while sliding, got {self.slip!r}')

    @property
    def stuck(self) -> bool:
        """True while the housing sticks to the ground (slip == 0)."""
        return self.slip == 0


@dataclasses.dataclass(frozen=True)
class Samples:
    """The motion at sample times: 1-D arrays of equal length.

    t (s, offsets from the start), x (m), x_dot (m/s), xi (m), xi_dot (m/s),
    force: solenoid force Fe (N), friction: friction force on the housing (N),
    stuck: housing at rest in a stick phase (bool), current: normalised coil
    current (-; NaN when the motion was driven by forces, not voltages).
    """

    t: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    xi: np.ndarray
    xi_dot: np.ndarray
    force: np.ndarray
    friction: np.ndarray
    stuck: np.ndarray
    current: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


def _as_pieces(forces: Sequence[float] | np.ndarray, durations: Sequence[float] | np.ndarray,
               name: str = 'forces', unit: str = 'N') -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 arrays of the pieces' values (forces N, or `name` in `unit`) and durations (s)."""
    force_array = np.ascontiguousarray(forces, dtype=np.float64)
    duration_array = np.ascontiguousarray(durations, dtype=np.float64)
    if force_array.ndim != 1 or duration_array.ndim != 1:
        raise ValueError(f'{name} and durations must be 1-D sequences')
    if force_array.shape != duration_array.shape:
        raise ValueError(f'{name} and durations must have the same length, '
                         f'got {force_array.size} and {duration_array.size}')
    if force_array.size:
        # A sum is finite only if every term is (short of overflow near 1e308).
        if not math.isfinite(force_array.sum()):
            raise ValueError(f'{name} must be finite ({unit})')
        if not (math.isfinite(duration_array.sum()) and duration_array.min() >= 0.0):
            raise ValueError('durations must be finite and >= 0 s')
    return force_array, duration_array


def _as_sample_times(sample_times, total: float) -> np.ndarray:
    times = np.ascontiguousarray(sample_times, dtype=np.float64)
    if times.ndim != 1:
        raise ValueError('sample_times must be a 1-D array of offsets (s)')
    if times.size:
        first = float(times[0])
        last = float(times[-1])
        if not math.isfinite(times.sum()):
            raise ValueError('sample_times must be finite')
        if first < 0.0 or last > total + _END_RTOL * max(1.0, total):
            raise ValueError(f'sample_times must lie in [0, {total!r}] s, got [{first!r}, {last!r}]')
        if times.size > 1 and (times[1:] < times[:-1]).any():
            raise ValueError('sample_times must be sorted in increasing order')
    return times


def _samples(times: np.ndarray, out: np.ndarray, current: np.ndarray) -> Samples:
    return Samples(t=times, x=out[_kernel.OUT_X], x_dot=out[_kernel.OUT_X_DOT], xi=out[_kernel.OUT_XI],
                   xi_dot=out[_kernel.OUT_XI_DOT], force=out[_kernel.OUT_FORCE],
                   friction=out[_kernel.OUT_FRICTION], stuck=out[_kernel.OUT_STUCK] != 0.0, current=current)


def _require_closed_form(params: ModelParams) -> None:
    if not params.closed_form:
        raise ValueError('this model\'s force depends on the coil current and the core position '
                         '(coil_time_constant, force_gradient or air_gap set): drive it by voltages '
                         '(propagate_voltages), not by forces')


# A state may lie past a stop by this share of the stop's distance (round-off); it is put on it.
_STOP_RTOL = 1e-9


def _check_stroke(params: ModelParams, state: CapsuleState) -> None:
    """ValueError when the state's core lies beyond an end stop of the model."""
    if params.stop_forward > 0.0 and state.xi > params.stop_forward * (1.0 + _STOP_RTOL):
        raise ValueError(f'state.xi = {state.xi!r} m lies beyond the forward stop at '
                         f'stop_forward = {params.stop_forward!r} m')
    if params.stop_backward > 0.0 and state.xi < -params.stop_backward * (1.0 + _STOP_RTOL):
        raise ValueError(f'state.xi = {state.xi!r} m lies beyond the backward stop at '
                         f'-stop_backward = {-params.stop_backward!r} m')


def _run(params: ModelParams, state: CapsuleState, force_array: np.ndarray, duration_array: np.ndarray,
         total: float, sample_times, current: float) -> tuple[CapsuleState, Samples | None]:
    """Closed-form motion through force pieces; `current` is the final state's coil current."""
    _check_stroke(params, state)
    no_samples = sample_times is None
    times = _NO_TIMES if no_samples else _as_sample_times(sample_times, total)
    out = np.empty((_kernel.N_OUT, times.size))
    acc = _kernel.new_accumulators()
    x, v, xi, w, mode, _ = _kernel.run_pieces(params.kernel_constants, float(state.x), float(state.x_dot),
                                              float(state.xi), float(state.xi_dot), force_array,
                                              duration_array, times, out, acc)
    final = CapsuleState(x=x, x_dot=v, xi=xi, xi_dot=w, slip=int(mode), current=current)
    if no_samples:
        return final, None
    return final, _samples(times, out, np.full(times.size, np.nan))


_NO_TIMES = np.empty(0)


def propagate_piecewise(params: ModelParams, state: CapsuleState, forces, durations,
                        sample_times=None) -> tuple[CapsuleState, Samples | None]:
    """Exact motion through consecutive pieces of constant solenoid force (closed-form models only).

    forces: force Fe of each piece (N); durations: length of each piece (s, >= 0).
    sample_times: sorted offsets (s) from the start in [0, sum(durations)]
    at which to report the motion, or None. Returns the final state and the
    samples (None without sample_times). A model with coil lag or a force
    gradient has no force independent of the motion: use propagate_voltages.
    """
    _require_closed_form(params)
    force_array, duration_array = _as_pieces(forces, durations)
    return _run(params, state, force_array, duration_array, float(duration_array.sum()), sample_times,
                state.current)


def propagate(params: ModelParams, state: CapsuleState, force: float, duration: float,
              sample_times=None) -> tuple[CapsuleState, Samples | None]:
    """Exact motion under a constant solenoid force (N) for duration (s, >= 0) (closed-form models only).

    sample_times: sorted offsets (s) in [0, duration], or None. Returns the
    final state and the samples (None without sample_times).
    """
    _require_closed_form(params)
    if not math.isfinite(force):
        raise ValueError(f'force must be finite (N), got {force!r}')
    if not (math.isfinite(duration) and duration >= 0.0):
        raise ValueError(f'duration must be finite and >= 0 s, got {duration!r}')
    return _run(params, state, np.array((float(force),)), np.array((float(duration),)), float(duration),
                sample_times, state.current)


def voltage_forces(params: ModelParams, voltages: np.ndarray) -> np.ndarray:
    """Force (N) of each voltage (V) for a closed-form model: F0 sign(u) |u|^n, u = U / nominal_voltage.

    With the ideal force law it is U * (F0 / nominal_voltage), the same
    floating-point operations the simulator always used.
    """
    if params.force_exponent == 1.0:
        return voltages * (params.F0 / params.nominal_voltage)
    u = voltages / params.nominal_voltage
    return np.sign(u) * params.F0 * np.abs(u) ** params.force_exponent


def propagate_voltages(params: ModelParams, state: CapsuleState, voltages, durations,
                       sample_times=None, *,
                       steps_per_period: float | None = None) -> tuple[CapsuleState, Samples | None]:
    """Motion through consecutive pieces of constant supply voltage, for any model of the family.

    voltages: the voltage U of each piece (V); durations: length of each
    piece (s, >= 0); sample_times as for propagate_piecewise. The coil
    current starts at state.current and the final state carries it on.
    Closed-form models are solved exactly; otherwise by the integrator
    (steps_per_period: its accuracy, default 60; see model._kernel).
    """
    voltage_array, duration_array = _as_pieces(voltages, durations, 'voltages', 'V')
    total = float(duration_array.sum())
    drives = voltage_array / params.nominal_voltage
    if params.closed_form:
        final_current = float(drives[-1]) if drives.size else state.current
        final, samples = _run(params, state, voltage_forces(params, voltage_array), duration_array, total,
                              sample_times, final_current)
        if samples is not None:
            if drives.size:
                edges = np.cumsum(duration_array)
                piece = np.minimum(np.searchsorted(edges, samples.t, side='right'), drives.size - 1)
                current = drives[piece]
            else:
                current = np.full(samples.t.size, state.current)
            samples = dataclasses.replace(samples, current=current)
        return final, samples
    _check_stroke(params, state)
    constants = params.kernel_constants if steps_per_period is None \
        else params.integrator_constants(steps_per_period)
    times = _NO_TIMES if sample_times is None else _as_sample_times(sample_times, total)
    out = np.empty((_kernel.N_OUT, times.size))
    acc = _kernel.new_accumulators()
    x, v, xi, w, current, mode, _ = _kernel.integrate_pieces(
        constants, float(state.x), float(state.x_dot), float(state.xi), float(state.xi_dot),
        float(state.current), drives, duration_array, times, out, acc)
    final = CapsuleState(x=x, x_dot=v, xi=xi, xi_dot=w, slip=int(mode), current=current)
    if sample_times is None:
        return final, None
    return final, _samples(times, out, out[_kernel.OUT_CURRENT].copy())
