"""Reference solution of eqs. (1)-(5) with scipy's general-purpose integrator (tests and benchmarks only).

An independent check of the exact model and of the integrator of the
electromechanical model: each mode (slide forward, slide backward, stick)
is integrated numerically with solve_ivp (DOP853 by default) and terminal
events for its mode switches and for the extrema of the quantity a switch
watches (so that no switch hides inside one step); the mode logic of eq. (5), the coil equation
(integrated as a state, not in closed form) and the force law are written
out again here rather than shared with the kernels. The steady state is
found by plain iteration of periods, as a time-stepping simulation would.
Models with end stops, the gap law or back-EMF take a path of their own
(_general_piece): stop events, the same impact law and resting contact as
the kernel (see capsubot_sim.model._kernel), written out again, with an
extremum event for every watched quantity. Slow by design; not for
production use.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from capsubot_sim.model.params import ModelParams

DEFAULT_RTOL = 1e-9
DEFAULT_ATOL = 1e-13
# |c xi - Fe| within this relative band of N is at the static-friction threshold.
_THRESHOLD_RTOL = 1e-9


@dataclasses.dataclass(frozen=True)
class ReferenceSteadyState:
    """Result of reference_steady_state: velocity (m/s), whether the period-to-period change fell
    below tol, periods simulated, the last change (scaled like the exact model's residual) and the
    state (x_dot, xi, xi_dot) at the period boundary."""

    velocity: float
    converged: bool
    periods: int
    residual: float
    orbit: tuple[float, float, float]


def _mode_after(params: ModelParams, v: float, xi: float, w: float, fe: float) -> int:
    """Friction mode following a state with the force fe: +1/-1 slide, 0 stick (eq. 5)."""
    if v != 0.0:
        return 1 if v > 0.0 else -1
    f = params.c * xi - fe
    band = _THRESHOLD_RTOL * params.N
    if abs(f) > params.N + band:
        return 1 if f > 0.0 else -1
    if abs(f) < params.N - band:
        return 0
    direction = math.copysign(1.0, f) if f != 0.0 else math.copysign(1.0, w)
    return int(direction) if direction * w > 0.0 else 0


def _rhs(params: ModelParams, mode: int, fe: float):
    big_m, small_m, c, n = params.M, params.m, params.c, params.N

    def slide(_t, y):
        acc_x = (c * y[2] - fe - n * mode) / big_m
        return (y[1], acc_x, y[3], (fe - c * y[2]) / small_m - acc_x)

    def stick(_t, y):
        return (0.0, 0.0, y[3], (fe - c * y[2]) / small_m)

    return stick if mode == 0 else slide


def _events(params: ModelParams, mode: int, fe: float):
    if mode != 0:
        def stops(_t, y):
            return y[1]
        stops.terminal = True
        stops.direction = -mode
        return [stops]

    def exceeds_forward(_t, y):
        return params.c * y[2] - fe - params.N

    def exceeds_backward(_t, y):
        return params.c * y[2] - fe + params.N

    exceeds_forward.terminal = True
    exceeds_forward.direction = 1
    exceeds_backward.terminal = True
    exceeds_backward.direction = -1
    return [exceeds_forward, exceeds_backward]


def _turning_event(turns, direction: float):
    """A terminal event at the next extremum of the quantity the mode's switch watches.

    Between such extrema that quantity is monotone, so solve_ivp's sign test
    cannot step over a switch whose crossing and return fall in one step.
    direction: of the next crossing of `turns` (0 at first; then opposite to the last).
    A quantity that is zero and stays so (an equilibrium) would stop every
    segment at its start: the callers then leave the event out (turns None).
    """
    def event(t, y):
        return turns(t, y)
    event.terminal = True
    event.direction = direction
    return event


def _never(_t, _y) -> float:
    """An event that never fires (keeps the switches' indices when one is left out)."""
    return 1.0


_never.terminal = True


def _solve_segment(rhs, t: float, t_end: float, y: np.ndarray, switches: list, turns, direction: float,
                   **options):
    """solve_ivp to the first mode switch or extremum; a switch before the extremum is always found.

    solve_ivp tests each event's sign over whole steps only; a step that
    ends at an extremum may hide a switch that crossed and came back over
    the full step. Between the segment start and the extremum the watched
    quantity is monotone, so a switch there shows as a sign change of its
    event between the two ends: then that stretch is solved again with the
    switches alone, which finds it.

    A switch whose quantity is exactly zero at the start (a slide that just
    began from rest, x_dot = 0) moves away from zero until the extremum, so
    it is left out up to there: solve_ivp's root finder would otherwise
    return the start itself whenever the quantity is back across zero by the
    end of the first step, and the segment would end where it began, again
    and again (found by hypothesis: a backward slide of 0.16 ms after a stop).
    """
    # turns None: the watched quantity stands still (an equilibrium): switches only.
    return _solve_watching(rhs, t, t_end, y, switches, [] if turns is None else [turns], [direction], **options)


def _next_direction(turns, rhs, t: float, y: np.ndarray) -> float:
    """Direction for the turning event after one at (t, y): opposite to how `turns` crossed there."""
    dt = 1e-9
    rate = turns(t + dt, y + dt * np.asarray(rhs(t, y))) - turns(t, y)
    return -1.0 if rate > 0.0 else 1.0


def reference_piece(params: ModelParams, y: np.ndarray, fe: float, duration: float, *,
                    method: str = 'DOP853', rtol: float = DEFAULT_RTOL,
                    atol: float = DEFAULT_ATOL) -> tuple[np.ndarray, float]:
    """Integrate state y = (x, x_dot, xi, xi_dot) through one piece of constant force fe (N) for duration (s).

    Returns the final state and N * integral |x_dot| dt over the piece (J).
    """
    y = np.array(y, dtype=float)
    t = 0.0
    friction_work = 0.0
    mode = _mode_after(params, y[1], y[2], y[3], fe)
    direction = 0.0
    stalled = 0  # segments in a row that ended at their start on an extremum
    for _ in range(100000):
        if t >= duration:
            break
        rhs = _rhs(params, mode, fe)
        if mode != 0:  # extrema of x_dot (x'' = 0)
            def turns(_t, state, mode=mode):
                return params.c * state[2] - fe - params.N * mode
        else:  # extrema of c xi - Fe (xi_dot = 0)
            def turns(_t, state):
                return state[3]
        switches = _events(params, mode, fe)
        solution = _solve_segment(rhs, t, duration, y, switches, None if stalled > 1 else turns, direction,
                                  method=method, rtol=rtol, atol=atol)
        if solution.status < 0:
            raise RuntimeError(f'solve_ivp failed: {solution.message}')
        if mode != 0:
            friction_work += params.N * abs(solution.y[0, -1] - y[0])
        y = solution.y[:, -1].copy()
        stalled = stalled + 1 if float(solution.t[-1]) == t else 0
        t = float(solution.t[-1])
        if solution.status != 1:
            break
        if not any(len(times) for times in solution.t_events[:len(switches)]):  # an extremum: same mode on
            direction = _next_direction(turns, rhs, t, y)
            continue
        stalled = 0
        direction = 0.0
        if mode != 0:
            y[1] = 0.0
            mode = _mode_after(params, 0.0, y[2], y[3], fe)
        else:
            mode = 1 if params.c * y[2] - fe > 0.0 else -1
    else:
        raise RuntimeError('reference integration made no progress')
    return y, friction_work


def _force(params: ModelParams, current: float, xi: float) -> float:
    """Fe = F0 sign(i) |i|^n (1 + force_gradient xi) (N)."""
    return (math.copysign(params.F0 * abs(current) ** params.force_exponent, current)
            * (1.0 + params.force_gradient * xi))


def _electromechanical_rhs(params: ModelParams, mode: int, drive: float):
    """Right-hand side on y = (x, x_dot, xi, xi_dot, i) with the coil current as a state."""
    big_m, small_m, c, n, tau = params.M, params.m, params.c, params.N, params.coil_time_constant

    def rhs(_t, y):
        current = y[4] if tau > 0.0 else drive
        fe = _force(params, current, y[2])
        di = (drive - y[4]) / tau if tau > 0.0 else 0.0
        if mode == 0:
            return (0.0, 0.0, y[3], (fe - c * y[2]) / small_m, di)
        acc_x = (c * y[2] - fe - n * mode) / big_m
        return (y[1], acc_x, y[3], (fe - c * y[2]) / small_m - acc_x, di)

    return rhs


def _force_rate(params: ModelParams, current: float, drive: float, xi: float, w: float) -> float:
    """dFe/dt (N/s) along the motion, the current following tau di/dt = u - i."""
    tau = params.coil_time_constant
    di = (drive - current) / tau if tau > 0.0 else 0.0
    n = params.force_exponent
    law = math.copysign(params.F0 * abs(current) ** n, current)
    slope = params.F0 * n * abs(current) ** (n - 1.0) if current != 0.0 else (params.F0 if n == 1.0 else 0.0)
    return slope * di * (1.0 + params.force_gradient * xi) + law * params.force_gradient * w


def _needs_general_path(params: ModelParams) -> bool:
    return params.has_stops or params.air_gap > 0.0 or params.back_emf


def reference_voltage_piece(params: ModelParams, y: np.ndarray, drive: float, duration: float, *,
                            method: str = 'DOP853', rtol: float = DEFAULT_RTOL,
                            atol: float = DEFAULT_ATOL) -> np.ndarray:
    """Integrate y = (x, x_dot, xi, xi_dot, i) through a piece of constant drive u = U / nominal_voltage."""
    if _needs_general_path(params):
        return _general_piece(params, y, drive, duration, method=method, rtol=rtol, atol=atol)[0]
    y = np.array(y, dtype=float)
    t = 0.0
    mode = _general_free_mode(params, y, drive)
    tau = params.coil_time_constant
    direction = 0.0
    stalled = 0  # segments in a row that ended at their start on an extremum

    def current_of(state):
        return state[4] if tau > 0.0 else drive

    for _ in range(100000):
        if t >= duration:
            break

        def threshold(sign):
            def event(_t, state):
                return params.c * state[2] - _force(params, current_of(state), state[2]) - sign * params.N
            event.terminal = True
            event.direction = sign
            return event

        if mode != 0:
            def stops(_t, state):
                return state[1]
            stops.terminal = True
            stops.direction = -mode
            events = [stops]

            def turns(_t, state, mode=mode):  # x'' = 0
                return params.c * state[2] - _force(params, current_of(state), state[2]) - params.N * mode
        else:
            events = [threshold(1.0), threshold(-1.0)]

            def turns(_t, state):  # d(c xi - Fe)/dt = 0
                return params.c * state[3] - _force_rate(params, current_of(state), drive, state[2], state[3])
        rhs = _electromechanical_rhs(params, mode, drive)
        solution = _solve_segment(rhs, t, duration, y, events, None if stalled > 1 else turns, direction,
                                  method=method, rtol=rtol, atol=atol)
        if solution.status < 0:
            raise RuntimeError(f'solve_ivp failed: {solution.message}')
        y = solution.y[:, -1].copy()
        stalled = stalled + 1 if float(solution.t[-1]) == t else 0
        t = float(solution.t[-1])
        if solution.status != 1:
            break
        if not any(len(times) for times in solution.t_events[:len(events)]):  # an extremum: same mode on
            direction = _next_direction(turns, rhs, t, y)
            continue
        stalled = 0
        direction = 0.0
        if mode != 0:
            y[1] = 0.0
            mode = _general_free_mode(params, y, drive)
        else:
            mode = 1 if params.c * y[2] - _force(params, current_of(y), y[2]) > 0.0 else -1
    else:
        raise RuntimeError('reference integration made no progress')
    if tau == 0.0:
        y[4] = drive
    return y


def reference_steady_state(params: ModelParams, period: float, duty: float, force: float | None = None, *,
                           amplitude: float | None = None, tol: float = 1e-10, max_periods: int = 5000,
                           method: str = 'DOP853', rtol: float = DEFAULT_RTOL,
                           atol: float = DEFAULT_ATOL) -> ReferenceSteadyState:
    """Steady state of PWM (eq. 4) by simulating period after period from rest until the state at the
    period boundary changes by less than tol (scaled like the exact model's residual).

    Closed-form models are driven by the force (force, N, or that of amplitude, V); the others by
    the on-voltage amplitude (V, default the nominal voltage) through the coil equation.
    """
    if not params.closed_form or _needs_general_path(params):
        if force is not None:  # the on-voltage that gives this force (closed-form models with stops)
            amplitude = params.nominal_voltage * (float(force) / params.F0) ** (1.0 / params.force_exponent)
        return _reference_voltage_steady_state(params, period, duty, amplitude, tol, max_periods,
                                               method, rtol, atol)
    if amplitude is not None:
        force = params.force_at_voltage(amplitude)
    amplitude = params.F0 if force is None else float(force)
    on = duty * period
    v_ref = amplitude * params.omega / params.c
    scale = np.array([v_ref, amplitude / params.c, v_ref])
    y = np.zeros(4)
    change = math.inf
    distance = math.nan
    for count in range(1, max_periods + 1):  # noqa: B007 (the periods it took, returned below)
        y_start = y.copy()
        y, _ = reference_piece(params, y, amplitude, on, method=method, rtol=rtol, atol=atol)
        y, _ = reference_piece(params, y, 0.0, period - on, method=method, rtol=rtol, atol=atol)
        distance = y[0] - y_start[0]
        change = float(np.max(np.abs((y[1:] - y_start[1:]) / scale)))
        if change <= tol:
            break
        y[0] = 0.0
    return ReferenceSteadyState(velocity=distance / period, converged=change <= tol, periods=count,
                                residual=change, orbit=(float(y[1]), float(y[2]), float(y[3])))


def _reference_voltage_steady_state(params: ModelParams, period: float, duty: float, amplitude: float | None,
                                    tol: float, max_periods: int, method: str, rtol: float,
                                    atol: float) -> ReferenceSteadyState:
    voltage = params.nominal_voltage if amplitude is None else float(amplitude)
    drive = voltage / params.nominal_voltage
    force = params.force_at_voltage(voltage)
    on = duty * period
    v_ref = force * params.omega / params.c
    scale = np.array([v_ref, force / params.c, v_ref, 1.0])
    y = np.zeros(5)
    change = math.inf
    distance = math.nan
    for count in range(1, max_periods + 1):  # noqa: B007 (the periods it took, returned below)
        y_start = y.copy()
        y = reference_voltage_piece(params, y, drive, on, method=method, rtol=rtol, atol=atol)
        y = reference_voltage_piece(params, y, 0.0, period - on, method=method, rtol=rtol, atol=atol)
        distance = y[0] - y_start[0]
        change = float(np.max(np.abs((y[1:] - y_start[1:]) / scale)))
        if change <= tol:
            break
        y[0] = 0.0
    return ReferenceSteadyState(velocity=distance / period, converged=change <= tol, periods=count,
                                residual=change, orbit=(float(y[1]), float(y[2]), float(y[3])))


# --- End stops, the gap law and back-EMF (written out again, independently of the kernel) -------

# A rebound slower than this share of omega (s1 + s2) ends in resting contact (the kernel's rule).
_CONTACT_REBOUND_RTOL = 1e-6


def _shape(params: ModelParams, xi: float) -> float:
    """G(xi) of the force law: (g0 / (g0 - xi))^2 with an air gap, else 1 + force_gradient xi."""
    if params.air_gap > 0.0:
        return (params.air_gap / (params.air_gap - xi)) ** 2
    return 1.0 + params.force_gradient * xi


def _general_force(params: ModelParams, current: float, xi: float) -> float:
    return math.copysign(params.F0 * abs(current) ** params.force_exponent, current) * _shape(params, xi)


def _coil_rate(params: ModelParams, drive: float, current: float, xi: float, w: float) -> float:
    """di/dt from d(L(xi) I)/dt = U - R I over R I_nominal, L(xi)/R = tau0 (1 - beta + beta g0 / (g0 - xi))."""
    tau0 = params.coil_time_constant
    if not tau0 > 0.0:
        return 0.0
    beta = params.inductance_gap_share
    if beta > 0.0:
        gap = params.air_gap - xi
        tau = tau0 * (1.0 - beta + beta * params.air_gap / gap)
        slope = tau0 * beta * params.air_gap / gap ** 2
        return (drive - current - current * slope * w) / tau
    return (drive - current) / tau0


def _general_force_rate(params: ModelParams, drive: float, y: np.ndarray) -> float:
    """dFe/dt (N/s) along the free motion of y = (x, x_dot, xi, xi_dot, i)."""
    lagging = params.coil_time_constant > 0.0
    current = y[4] if lagging else drive
    di = _coil_rate(params, drive, y[4], y[2], y[3]) if lagging else 0.0
    n = params.force_exponent
    law = math.copysign(params.F0 * abs(current) ** n, current)
    slope = params.F0 * n * abs(current) ** (n - 1.0) if current != 0.0 else (params.F0 if n == 1.0 else 0.0)
    if params.air_gap > 0.0:
        shape_slope = 2.0 * params.air_gap ** 2 / (params.air_gap - y[2]) ** 3
    else:
        shape_slope = params.force_gradient
    return slope * di * _shape(params, y[2]) + law * shape_slope * y[3]


def _levels(params: ModelParams) -> list[tuple[int, float]]:
    """(side, xi of the stop) of each stop the model has."""
    levels = []
    if params.stop_forward > 0.0:
        levels.append((1, params.stop_forward))
    if params.stop_backward > 0.0:
        levels.append((-1, -params.stop_backward))
    return levels


def _general_rhs(params: ModelParams, mode: int, contact: int, drive: float):
    big_m, small_m, c, n = params.M, params.m, params.c, params.N
    lagging = params.coil_time_constant > 0.0

    def rhs(_t, y):
        current = y[4] if lagging else drive
        di = _coil_rate(params, drive, y[4], y[2], y[3]) if lagging else 0.0
        if contact != 0:
            return (y[1], -mode * n / (big_m + small_m), 0.0, 0.0, di)
        fe = _general_force(params, current, y[2])
        if mode == 0:
            return (0.0, 0.0, y[3], (fe - c * y[2]) / small_m, di)
        acc_x = (c * y[2] - fe - n * mode) / big_m
        return (y[1], acc_x, y[3], (fe - c * y[2]) / small_m - acc_x, di)

    return rhs


def _pressing(params: ModelParams, side: int, fe: float, v: float) -> float:
    """side (Fe - c xi - m x'') of a core resting on the stop of `side`, x'' the pair's acceleration."""
    level = params.stop_forward if side > 0 else -params.stop_backward
    housing = -math.copysign(params.N / (params.M + params.m), v) if v != 0.0 else 0.0
    return side * (fe - params.c * level - params.m * housing)


def _general_free_mode(params: ModelParams, y: np.ndarray, drive: float) -> int:
    """Mode of a free core after a state (eq. 5), the rate of |c xi - Fe| deciding at the threshold."""
    if y[1] != 0.0:
        return 1 if y[1] > 0.0 else -1
    lagging = params.coil_time_constant > 0.0
    current = y[4] if lagging else drive
    f = params.c * y[2] - _general_force(params, current, y[2])
    band = _THRESHOLD_RTOL * params.N
    if abs(f) > params.N + band:
        return 1 if f > 0.0 else -1
    if abs(f) < params.N - band:
        return 0
    dt = 1e-9
    later = y + dt * np.asarray(_general_rhs(params, 0, 0, drive)(0.0, y))
    rate = (params.c * later[2] - _general_force(params, later[4] if lagging else drive, later[2]) - f) / dt
    direction = math.copysign(1.0, f)
    return int(direction) if direction * rate > 0.0 else 0


def _rebound(params: ModelParams, y: np.ndarray) -> bool:
    """The impact on a stop: Newton's restitution on xi_dot, the momentum of core and housing kept
    (no impulsive friction); True when the rebound is slow enough to end in contact (then 0)."""
    w_before = y[3]
    w_after = -params.restitution * w_before
    plastic = abs(w_after) <= _CONTACT_REBOUND_RTOL * params.omega * (params.stop_backward + params.stop_forward)
    if plastic:
        w_after = 0.0
    y[1] += params.m / (params.M + params.m) * (w_before - w_after)
    y[3] = w_after
    return plastic


def _comes_to_rest(mode: int):
    """A terminal event where the housing's velocity, sliding in direction mode, reaches zero."""
    def stops(_t, state):
        return state[1]
    stops.terminal = True
    stops.direction = -mode
    return stops


def _solve_watching(rhs, t: float, t_end: float, y: np.ndarray, switches: list, turns: list,
                    directions: list, **options):
    """solve_ivp to the first switch or extremum of a watched quantity (several of them).

    As _solve_segment, with one extremum event per watched quantity: between the segment's
    start and its end every watched quantity is monotone, so a switch hidden inside the last
    step shows as a sign change of its event function, and that stretch is solved again with
    the switches alone. A switch exactly zero at the start is left out (see _solve_segment).
    Without quantities to watch, the switches alone.
    """
    if not turns:
        return solve_ivp(rhs, (t, t_end), y, events=switches, **options)
    watched = [_never if event(t, y) == 0.0 else event for event in switches]
    turning = [_turning_event(turn, direction) for turn, direction in zip(turns, directions, strict=True)]
    solution = solve_ivp(rhs, (t, t_end), y, events=watched + turning, **options)
    if solution.status != 1 or any(len(times) for times in solution.t_events[:len(watched)]):
        return solution
    t_turn = float(solution.t[-1])
    end = solution.y[:, -1]
    if any(event(t, y) * event(t_turn, end) < 0.0 for event in watched):
        again = solve_ivp(rhs, (t, t_turn), y, events=watched, **options)
        if again.status == 1:
            return again
    return solution


def _general_piece(params: ModelParams, y: np.ndarray, drive: float, duration: float, *, method: str,
                   rtol: float, atol: float) -> tuple[np.ndarray, dict]:
    """reference_voltage_piece for models with end stops, the gap law or back-EMF.

    Returns the final state and the piece's figures: impacts, time resting on a stop (s), xi extremes (m).
    """
    y = np.array(y, dtype=float)
    lagging = params.coil_time_constant > 0.0
    levels = _levels(params)
    figures = {'impacts': 0, 'contact_time': 0.0, 'xi_min': y[2], 'xi_max': y[2]}

    def current_of(state):
        return state[4] if lagging else drive

    def settle(state):
        """Contact side after a state on (or past) a stop; impacts a core moving into it."""
        for side, level in levels:
            if side * state[2] >= side * level:
                state[2] = level
                if side * state[3] > 0.0:
                    figures['impacts'] += 1
                    _rebound(params, state)
                if state[3] == 0.0 and _pressing(params, side, _general_force(params, current_of(state), level),
                                                 state[1]) > 0.0:
                    return side
                return 0
        return 0

    contact = settle(y)
    mode = (0 if y[1] == 0.0 else (1 if y[1] > 0.0 else -1)) if contact else _general_free_mode(params, y, drive)
    t = 0.0
    directions: dict[int, float] = {}
    stalled = 0
    for _ in range(100000):
        if t >= duration:
            break
        rhs = _general_rhs(params, mode, contact, drive)
        switches: list[Callable[..., float]] = []
        kinds: list[str | tuple[str, int]] = []
        turns: list[Callable[..., float]] = []
        if contact != 0:
            if mode != 0:
                switches.append(_comes_to_rest(mode))
                kinds.append('rest')

            def releases(_t, state, side=contact):
                return _pressing(params, side, _general_force(params, current_of(state), state[2]), state[1])
            releases.terminal = True
            releases.direction = -1
            switches.append(releases)
            kinds.append('release')
        else:
            if mode != 0:
                switches.append(_comes_to_rest(mode))
                kinds.append('stop')

                def accelerates(_t, state, mode=mode):
                    return params.c * state[2] - _general_force(params, current_of(state), state[2]) - params.N * mode
                turns.append(accelerates)
            else:
                for sign in (1.0, -1.0):
                    def exceeds(_t, state, sign=sign):
                        force = _general_force(params, current_of(state), state[2])
                        return params.c * state[2] - force - sign * params.N
                    exceeds.terminal = True
                    exceeds.direction = sign
                    switches.append(exceeds)
                    kinds.append('slip')

                def threshold_turns(_t, state):  # d(c xi - Fe)/dt = 0
                    return params.c * state[3] - _general_force_rate(params, drive, state)
                turns.append(threshold_turns)
            for side, level in levels:
                def reaches(_t, state, side=side, level=level):
                    return side * (level - state[2])
                reaches.terminal = True
                reaches.direction = -1
                switches.append(reaches)
                kinds.append(('hit', side))
            if levels:
                def core_turns(_t, state):
                    return state[3]
                turns.append(core_turns)
        used = [] if stalled > 1 else turns
        solution = _solve_watching(rhs, t, duration, y, switches, used,
                                   [directions.get(q, 0.0) for q in range(len(used))],
                                   method=method, rtol=rtol, atol=atol)
        if solution.status < 0:
            raise RuntimeError(f'solve_ivp failed: {solution.message}')
        figures['xi_min'] = min(figures['xi_min'], float(np.min(solution.y[2])))
        figures['xi_max'] = max(figures['xi_max'], float(np.max(solution.y[2])))
        if contact != 0:
            figures['contact_time'] += float(solution.t[-1]) - t
        y = solution.y[:, -1].copy()
        stalled = stalled + 1 if float(solution.t[-1]) == t else 0
        t = float(solution.t[-1])
        if solution.status != 1:
            break
        fired = [q for q, times in enumerate(solution.t_events[:len(switches)]) if len(times)]
        if not fired:  # an extremum of a watched quantity: same mode on
            turned = next(q for q, times in enumerate(solution.t_events[len(switches):]) if len(times))
            directions[turned] = _next_direction(used[turned], rhs, t, y)
            continue
        stalled = 0
        directions = {}
        kind = kinds[fired[0]]
        if kind == 'stop':
            y[1] = 0.0
            mode = _general_free_mode(params, y, drive)
        elif kind == 'slip':
            mode = 1 if params.c * y[2] - _general_force(params, current_of(y), y[2]) > 0.0 else -1
        elif kind == 'rest':
            y[1] = 0.0
            mode = 0
            if _pressing(params, contact, _general_force(params, current_of(y), y[2]), 0.0) <= 0.0:
                contact = 0
                mode = _general_free_mode(params, y, drive)
        elif kind == 'release':
            contact = 0
            y[3] = 0.0
            mode = _general_free_mode(params, y, drive)
        else:
            side = int(kind[1])
            y[2] = params.stop_forward if side > 0 else -params.stop_backward
            figures['impacts'] += 1
            plastic = _rebound(params, y)
            if plastic and _pressing(params, side, _general_force(params, current_of(y), y[2]), y[1]) > 0.0:
                contact = side
                mode = 0 if y[1] == 0.0 else (1 if y[1] > 0.0 else -1)
            else:
                mode = _general_free_mode(params, y, drive)
    else:
        raise RuntimeError('reference integration made no progress')
    if not lagging:
        y[4] = drive
    return y, figures
