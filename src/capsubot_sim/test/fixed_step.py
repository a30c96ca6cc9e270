"""An independent fixed-step integrator of the model family, for the tests only (not the project's engines).

Classical 4th-order Runge-Kutta at a fixed step on y = (x, x_dot, xi, xi_dot, i),
every equation written out again here from the paper and the model's
documentation (capsubot_sim.model.params): Coulomb friction with sticking
(eq. 5), the force F0 sign(i) |i|^n G(xi) with G = 1 + k xi or (g0 / (g0 - xi))^2,
the coil tau(xi) di/dt = u - i - i tau'(xi) xi_dot, end stops with Newton's
restitution and no impulsive friction, resting contact below the rebound
speed 1e-6 omega (s1 + s2). A step in which something switches (the housing
stops or starts to slip, the core reaches a stop or leaves one) is cut by
bisection at the first switch (60 halvings: to round-off), the switch
applied, and the rest of the step taken. Nothing is shared with
capsubot_sim.model._kernel but the physics.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

import capsubot_sim.model  # noqa: F401  (points numba's kernel cache at the project's before any @njit)

(P_BIG_M, P_SMALL_M, P_C, P_N, P_F0, P_TAU, P_EXPONENT, P_GRADIENT, P_GAP, P_BETA, P_BACK, P_FORWARD,
 P_RESTITUTION, P_CONTACT_SPEED) = range(14)
# Accumulated figures: distance (m), impacts, time resting on a stop (s), xi extremes (m).
F_DISTANCE, F_IMPACTS, F_CONTACT, F_XI_MIN, F_XI_MAX = range(5)


def pack(params) -> np.ndarray:
    """The parameter vector of a capsubot_sim.model.ModelParams."""
    omega = math.sqrt(params.c * (params.M + params.m) / (params.M * params.m))
    return np.array([params.M, params.m, params.c, params.mu * (params.M + params.m) * params.g, params.F0,
                     params.coil_time_constant, params.force_exponent, params.force_gradient, params.air_gap,
                     params.inductance_gap_share, params.stop_backward, params.stop_forward, params.restitution,
                     1e-6 * omega * (params.stop_backward + params.stop_forward)])


@njit(cache=True)
def _force(p, i, xi):
    magnitude = p[P_F0] * abs(i) ** p[P_EXPONENT]
    law = magnitude if i >= 0.0 else -magnitude
    if p[P_GAP] > 0.0:
        return law * (p[P_GAP] / (p[P_GAP] - xi)) ** 2
    return law * (1.0 + p[P_GRADIENT] * xi)


@njit(cache=True)
def _current(p, u, y):
    return y[4] if p[P_TAU] > 0.0 else u


@njit(cache=True)
def _rhs(p, mode, contact, u, y):
    d = np.zeros(5)
    if p[P_TAU] > 0.0:
        tau = p[P_TAU]
        slope = 0.0
        if p[P_BETA] > 0.0:
            gap = p[P_GAP] - y[2]
            tau = p[P_TAU] * (1.0 - p[P_BETA] + p[P_BETA] * p[P_GAP] / gap)
            slope = p[P_TAU] * p[P_BETA] * p[P_GAP] / (gap * gap)
        d[4] = (u - y[4] - y[4] * slope * y[3]) / tau
    if contact != 0:
        d[0] = y[1]
        d[1] = -mode * p[P_N] / (p[P_BIG_M] + p[P_SMALL_M])
        return d
    fe = _force(p, _current(p, u, y), y[2])
    core = (fe - p[P_C] * y[2]) / p[P_SMALL_M]
    d[2] = y[3]
    if mode == 0:
        d[3] = core
        return d
    housing = (p[P_C] * y[2] - fe - mode * p[P_N]) / p[P_BIG_M]
    d[0] = y[1]
    d[1] = housing
    d[3] = core - housing
    return d


@njit(cache=True)
def _rk4(p, mode, contact, u, y, h):
    k1 = _rhs(p, mode, contact, u, y)
    k2 = _rhs(p, mode, contact, u, y + 0.5 * h * k1)
    k3 = _rhs(p, mode, contact, u, y + 0.5 * h * k2)
    k4 = _rhs(p, mode, contact, u, y + h * k3)
    return y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def _level(p, side):
    return p[P_FORWARD] if side > 0 else -p[P_BACK]


@njit(cache=True)
def _pressing(p, side, u, y):
    """side (Fe - c xi - m x'') of the core resting on a stop (x'' of the sliding or sticking pair)."""
    housing = 0.0
    if y[1] > 0.0:
        housing = -p[P_N] / (p[P_BIG_M] + p[P_SMALL_M])
    elif y[1] < 0.0:
        housing = p[P_N] / (p[P_BIG_M] + p[P_SMALL_M])
    level = _level(p, side)
    return side * (_force(p, _current(p, u, y), level) - p[P_C] * level - p[P_SMALL_M] * housing)


@njit(cache=True)
def _free_mode(p, u, y):
    if y[1] > 0.0:
        return 1
    if y[1] < 0.0:
        return -1
    f = p[P_C] * y[2] - _force(p, _current(p, u, y), y[2])
    if abs(f) <= p[P_N]:
        return 0
    return 1 if f > 0.0 else -1


@njit(cache=True)
def _switch(p, mode, contact, u, y):
    """The switch a state past the end of a mode shows: 0 none, 1 housing at rest, 2 slip,
    3 forward stop, 4 backward stop, 5 release from the stop."""
    if contact != 0:
        if mode != 0 and mode * y[1] <= 0.0:
            return 1
        if _pressing(p, contact, u, y) <= 0.0:
            return 5
        return 0
    if p[P_FORWARD] > 0.0 and y[2] > p[P_FORWARD]:
        return 3
    if p[P_BACK] > 0.0 and y[2] < -p[P_BACK]:
        return 4
    if mode != 0:
        return 1 if mode * y[1] <= 0.0 else 0
    f = p[P_C] * y[2] - _force(p, _current(p, u, y), y[2])
    return 2 if abs(f) > p[P_N] else 0


@njit(cache=True)
def _impact(p, y, figures):
    w = y[3]
    rebound = -p[P_RESTITUTION] * w
    plastic = abs(rebound) <= p[P_CONTACT_SPEED]
    if plastic:
        rebound = 0.0
    y[1] += p[P_SMALL_M] / (p[P_BIG_M] + p[P_SMALL_M]) * (w - rebound)
    y[3] = rebound
    figures[F_IMPACTS] += 1.0
    return plastic


@njit(cache=True)
def _apply(p, switch, mode, contact, u, y, figures):
    """The state and (mode, contact) after a switch."""
    if switch == 1:
        y[1] = 0.0
        if contact != 0:
            if _pressing(p, contact, u, y) > 0.0:
                return 0, contact
            return _free_mode(p, u, y), 0
        return _free_mode(p, u, y), 0
    if switch == 2:
        f = p[P_C] * y[2] - _force(p, _current(p, u, y), y[2])
        return (1 if f > 0.0 else -1), 0
    if switch == 5:
        y[3] = 0.0
        return _free_mode(p, u, y), 0
    side = 1 if switch == 3 else -1
    y[2] = _level(p, side)
    plastic = _impact(p, y, figures)
    if plastic and _pressing(p, side, u, y) > 0.0:
        return (0 if y[1] == 0.0 else (1 if y[1] > 0.0 else -1)), side
    return _free_mode(p, u, y), 0


@njit(cache=True)
def _note(figures, xi):
    figures[F_XI_MIN] = min(figures[F_XI_MIN], xi)
    figures[F_XI_MAX] = max(figures[F_XI_MAX], xi)


@njit(cache=True)
def run(p, drives, durations, y0, step, figures):
    """Integrate from y0 through pieces of constant drive u (durations s) at steps of at most `step` (s).

    Returns the final state; figures (F_*) are added to (extremes: kept).
    """
    y = y0.copy()
    x_start = y[0]
    mode = _free_mode(p, drives[0], y)
    contact = 0
    for q in range(drives.shape[0]):
        u = drives[q]
        n_steps = max(1, int(math.ceil(durations[q] / step)))
        h = durations[q] / n_steps
        # A core resting on a stop at the start of the piece stays if still pressed.
        if contact != 0 and _pressing(p, contact, u, y) <= 0.0:
            contact = 0
            mode = _free_mode(p, u, y)
        elif contact == 0:
            mode = _free_mode(p, u, y)
        for _ in range(n_steps):
            remaining = h
            for _ in range(10000):
                trial = _rk4(p, mode, contact, u, y, remaining)
                switch = _switch(p, mode, contact, u, trial)
                if switch == 0:
                    if contact != 0:
                        figures[F_CONTACT] += remaining
                    y = trial
                    _note(figures, y[2])
                    break
                lo = 0.0
                hi = remaining
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    if _switch(p, mode, contact, u, _rk4(p, mode, contact, u, y, mid)) == 0:
                        lo = mid
                    else:
                        hi = mid
                y_event = _rk4(p, mode, contact, u, y, hi)
                switch = _switch(p, mode, contact, u, y_event)
                if contact != 0:
                    figures[F_CONTACT] += hi
                y = y_event
                mode, contact = _apply(p, switch, mode, contact, u, y, figures)
                _note(figures, y[2])
                remaining -= hi
                if remaining <= 0.0:
                    break
    figures[F_DISTANCE] += y[0] - x_start
    return y


def new_figures() -> np.ndarray:
    figures = np.zeros(5)
    figures[F_XI_MIN] = np.inf
    figures[F_XI_MAX] = -np.inf
    return figures


def pwm_periods(params, period: float, duty: float, periods: int, y0=None, *, step: float = 2e-5,
                voltage: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`periods` PWM periods (on-voltage `voltage`, default nominal) from y0 (default rest, i = 0).

    Returns (final state, per-period distances m).
    """
    p = pack(params)
    drive = (params.nominal_voltage if voltage is None else voltage) / params.nominal_voltage
    drives = np.array([drive, 0.0])
    durations = np.array([duty * period, (1.0 - duty) * period])
    y = np.zeros(5) if y0 is None else np.array(y0, dtype=float)
    distances = np.empty(periods)
    for q in range(periods):
        figures = new_figures()
        y = run(p, drives, durations, y, step, figures)
        distances[q] = figures[F_DISTANCE]
    return y, distances
