"""The compiled physics kernel: the single implementation of eqs. (1)-(5) and of the model family.

It is one module on purpose: numba's cache of a function is invalidated by
a change of its own source file only, so a kernel split over files could
run a stale copy of a changed callee. Everything in capsubot_sim.model
(propagation, sampling, the Poincare map, steady states, grids) runs through
these numba functions; the public modules are thin wrappers that validate
input and build result objects.

Two engines. The closed form, where the force Fe is a function of time
alone (no coil lag, no force gradient), is exact; the integrator (the
second section) solves the electromechanical model with located events.

Motion in each mode, with the solenoid force Fe constant over a piece:

* slide in direction s (x_dot has sign s, friction -N s): the core offset
  u = xi - xi_eq, xi_eq = Fe/c + s N m / (c (M + m)), oscillates harmonically
  with omega (eq. 7); the housing acceleration is x'' = (c/M) u - s N/(M + m),
  so x_dot is a sinusoid plus a linear term and x follows by integration;
* stick (x_dot = 0, |c xi - Fe| <= N): u = xi - Fe/c oscillates with
  sqrt(c/m), the housing rests and friction is -(c xi - Fe).

Events are located exactly: in slide, x_dot is monotone between the analytic
zeros of x'' (where u = s N M / (c (M + m))), so its first zero is bracketed
and refined by safeguarded Newton to machine precision; in stick the time at
which |c u| reaches N while growing is analytic (arccos).

The constants array `k` (see make_constants) holds, in order:
M, m, c, N, omega, omega_stick = sqrt(c/m), N/(M+m), N m/(c (M+m)),
c/(M omega), N/c; then the engine and the constants of the
electromechanical extension (K_* below). With the integrator engine the
pieces are drives u = U / nominal_voltage instead of forces
(integrate_pieces), and the Poincare map, Newton's method and the grids
call it through period_map, unchanged otherwise.

End stops (stop_backward / stop_forward, both engines): the core's travel
relative to the housing ends at xi = -s1 and xi = +s2. Reaching a stop is an
event like the stick-slip ones (closed form: the harmonic xi(t) reaches the
level, arccos; integrator: located like the others). The impact law:

* friction is not impulsive: the Coulomb force is bounded by N = mu (M+m) g
  (finite normal force), so its impulse over the instant of the impact is
  zero. The impact is therefore a collision of core and housing alone: the
  momentum (M + m) x_dot + m xi_dot is conserved (the centre of mass X of
  eq. (2) keeps its velocity) and the relative velocity reverses with
  Newton's coefficient of restitution e, xi_dot+ = -e xi_dot-, so that
  x_dot+ = x_dot- + m (1 + e) xi_dot- / (M + m). A sticking housing is thus
  kicked into sliding by every impact; the energy lost is
  (1/2) (M m / (M + m)) (1 - e^2) xi_dot-^2.
* resting contact: a core pressed into its stop bounces ever lower (the
  rebounds form a geometric series, infinitely many in a finite time). When
  the rebound speed e |xi_dot-| falls to CONTACT_REBOUND_RTOL * omega *
  (s1 + s2) or below (a millionth of a stroke-amplitude swing), the impact
  is taken as plastic and, if the core is pressed into the stop, it stays
  there: core and housing move as one body (xi = stop, xi_dot = 0; the
  housing slides with -s N/(M+m) or sticks, needing no friction at all) for
  as long as d (Fe - c xi - m x'') > 0, d = +1 at the forward stop and -1 at
  the backward one (the stop's force on the core pushes back). The release,
  where that falls to zero, is an event too.

The state carries no contact flag: a core resting on a stop is exactly at
it with xi_dot = 0, and whether it stays is decided from the force (so a
propagation may be cut into pieces anywhere).

Gap-dependent force and inductance (integrator): Fe = F0 sign(i) |i|^n G(xi)
with G = 1 + force_gradient xi or (g0 / (g0 - xi))^2; with a gap-dependent
inductance the coil current is a state of its own (back-EMF, see
capsubot_sim.model.params), integrated with the mechanics, and the Poincare
map acts on (x_dot, xi, xi_dot, i).
"""
from __future__ import annotations

import math

import numpy as np

from capsubot_common.cache import configure_numba_cache

configure_numba_cache()  # before the first @njit(cache=True): a writable cache on every install

from numba import njit  # noqa: E402

# Slots of the constants array `k` (ModelParams.kernel_constants). The first
# ten are those of the closed form; the rest describe the electromechanical
# extension and the integrator's accuracy.
(K_M, K_SMALL_M, K_C, K_N, K_OMEGA, K_OMEGA_STICK, K_A_SLIDE, K_XI_SLIDE, K_V_GAIN, K_U_STICK,
 K_ENGINE, K_F0, K_COIL_TAU, K_EXPONENT, K_GRADIENT, K_STEPS_PER_PERIOD) = range(16)
# End stops (distances s1, s2, m; 0: no stop), restitution (-), air gap g0 (m; 0: linear law),
# gap share of the inductance (0: no back-EMF), and the rebound speed below which an impact
# ends in resting contact (m/s).
(K_STOP_BACKWARD, K_STOP_FORWARD, K_RESTITUTION, K_AIR_GAP, K_GAP_SHARE, K_CONTACT_SPEED) = range(16, 22)
N_CONSTANTS = 22
# K_ENGINE values: the closed form (force is a function of time only) or the integrator.
ENGINE_CLOSED_FORM, ENGINE_INTEGRATOR = 0, 1

# |c xi - Fe| within this relative band of N counts as "at the threshold";
# the sign of its rate then decides between stick and slip (eq. 5 at equality).
THRESHOLD_RTOL = 1e-12
# Consecutive zero-length segments allowed before a kernel gives up: a
# consistent mode choice never needs more than two in a row.
MAX_ZERO_SEGMENTS = 16

# Accumulators filled by run_pieces (added to, in these slots); ACC_MAX_XI: the largest |xi|
# reached at a grid point (m), kept by the integrator only (where the force depends on xi);
# ACC_XI_MIN / ACC_XI_MAX: the extremes of xi (m, both engines; start them at +inf / -inf,
# see new_accumulators); ACC_IMPACTS: impacts at the stops; ACC_CONTACT_TIME: time the core
# rests on a stop (s); ACC_IMPACT_LOSS: kinetic energy lost in impacts (J).
ACC_DISTANCE, ACC_FRICTION_WORK, ACC_SOLENOID_WORK, ACC_STUCK_TIME, ACC_ON_TIME, ACC_MAX_XI = range(6)
ACC_XI_MIN, ACC_XI_MAX, ACC_IMPACTS, ACC_CONTACT_TIME, ACC_IMPACT_LOSS = range(6, 11)
N_ACC = 11
# Rows of the sample output array (OUT_CURRENT: the integrator's normalised coil current).
OUT_X, OUT_X_DOT, OUT_XI, OUT_XI_DOT, OUT_FORCE, OUT_FRICTION, OUT_STUCK, OUT_CURRENT = range(8)
N_OUT = 8

_M, _m, _C, _N, _OMEGA, _OMEGA_STICK, _A_SLIDE, _XI_SLIDE, _V_GAIN, _U_STICK = range(10)

_TWO_PI = 2.0 * math.pi
_EPS = 2.220446049250313e-16

# Relative finite-difference step of the map Jacobian (scaled units).
FD_STEP = 1e-7
# Newton iterations per attempt, and uphill steps in a row it may take.
MAX_NEWTON = 40
MAX_UPHILL = 3
# Periods of plain iteration after the first failed Newton attempt (doubling after each).
ITERATION_STRETCH = 50
# Scaled state beyond which the plain iteration counts as diverging (an unbounded resonance:
# with a force gradient the stiffness changes with the current, a parametric excitation):
# 1e4 static deflections F/c, tens of metres for the prototype, whose stroke is millimetres.
DIVERGED = 1e4
# Steady-state methods.
METHOD_NONE, METHOD_NEWTON, METHOD_ITERATION, METHOD_PERIOD2 = 0, 1, 2, 3
# Evaluation status of a point (evaluate_orbit) and why it is infeasible.
STATUS_CONVERGED, STATUS_AVERAGED, STATUS_INFEASIBLE, STATUS_UNSOLVED = 0, 1, 2, 3
REASON_NONE, REASON_DIVERGED, REASON_FORCE_REVERSAL, REASON_EXCURSION = 0, 1, 2, 3

# A rebound slower than this share of omega * (s1 + s2) ends in resting contact (see above).
CONTACT_REBOUND_RTOL = 1e-6
# A swing whose turning point passes a stop by less than this share of its amplitude only
# grazes it: no impact (the core touches with zero speed).
STOP_GRAZE_RTOL = 1e-12


@njit(cache=True)
def make_constants(M, m, c, N):
    """The constants array of the kernel from the masses (kg), spring (N/m) and friction N (N).

    The slots of the extension are zero: the closed-form engine.
    """
    k = np.zeros(N_CONSTANTS)
    omega = math.sqrt(c * (M + m) / (M * m))
    k[_M] = M
    k[_m] = m
    k[_C] = c
    k[_N] = N
    k[_OMEGA] = omega
    k[_OMEGA_STICK] = math.sqrt(c / m)
    k[_A_SLIDE] = N / (M + m)
    k[_XI_SLIDE] = N * m / (c * (M + m))
    k[_V_GAIN] = c / (M * omega)
    k[_U_STICK] = N / c
    return k


@njit(cache=True)
def select_mode(k, v, xi, w, fe):
    """Mode for the motion that follows a state: +1/-1 slide direction, 0 stick (eq. 5)."""
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    n = k[_N]
    f = k[_C] * xi - fe
    band = THRESHOLD_RTOL * (n + abs(fe) + abs(k[_C] * xi))
    if abs(f) > n + band:
        return 1 if f > 0.0 else -1
    if abs(f) < n - band:
        return 0
    # At the threshold: slip starts only if |c xi - Fe| is growing.
    if f > 0.0:
        direction = 1
    elif f < 0.0:
        direction = -1
    elif w > 0.0:
        direction = 1
    elif w < 0.0:
        direction = -1
    else:
        return 0
    if direction * w > 0.0:
        return direction
    return 0


@njit(cache=True)
def slide_state(k, s, fe, x0, v0, xi0, w0, t):
    """State (x, x_dot, xi, xi_dot) a time t (s) into a slide in direction s from (x0, v0, xi0, w0)."""
    omega = k[_OMEGA]
    xi_eq = fe / k[_C] + s * k[_XI_SLIDE]
    a = s * k[_A_SLIDE]
    amp_a = xi0 - xi_eq
    amp_b = w0 / omega
    theta = omega * t
    sin_t = math.sin(theta)
    cos_t = math.cos(theta)
    half = math.sin(0.5 * theta)
    one_minus_cos = 2.0 * half * half
    gain = k[_V_GAIN]
    xi = xi_eq + amp_a * cos_t + amp_b * sin_t
    w = omega * (amp_b * cos_t - amp_a * sin_t)
    v = v0 - a * t + gain * (amp_a * sin_t + amp_b * one_minus_cos)
    x = x0 + v0 * t - 0.5 * a * t * t + (gain / omega) * (amp_a * one_minus_cos + amp_b * (theta - sin_t))
    return x, v, xi, w


@njit(cache=True)
def _slide_velocity(k, s, v0, amp_a, amp_b, t):
    """Housing velocity and acceleration a time t into a slide (helper of slide_stop_time)."""
    omega = k[_OMEGA]
    theta = omega * t
    sin_t = math.sin(theta)
    cos_t = math.cos(theta)
    half = math.sin(0.5 * theta)
    a = s * k[_A_SLIDE]
    gain = k[_V_GAIN]
    v = v0 - a * t + gain * (amp_a * sin_t + amp_b * 2.0 * half * half)
    acc = -a + gain * omega * (amp_a * cos_t + amp_b * sin_t)
    return v, acc


@njit(cache=True)
def _refine_stop(k, s, v0, amp_a, amp_b, lo, hi):
    """Zero of s*x_dot in [lo, hi], where it is monotone, s*x_dot(lo) > 0 >= s*x_dot(hi)."""
    t = hi
    g_hi, dg_hi = _slide_velocity(k, s, v0, amp_a, amp_b, hi)
    if g_hi == 0.0:
        return hi
    g_lo, dg_lo = _slide_velocity(k, s, v0, amp_a, amp_b, lo)
    # Start from the secant point, then safeguarded Newton.
    g_lo *= s
    g_hi *= s
    t = lo + (hi - lo) * g_lo / (g_lo - g_hi)
    for _ in range(200):
        v, acc = _slide_velocity(k, s, v0, amp_a, amp_b, t)
        g = s * v
        dg = s * acc
        if g == 0.0:
            return t
        if g > 0.0:
            lo = t
        else:
            hi = t
        if hi - lo <= 4.0 * _EPS * hi:
            return hi
        if dg != 0.0:
            t_new = t - g / dg
        else:
            t_new = 0.5 * (lo + hi)
        if not (lo < t_new < hi):
            t_new = 0.5 * (lo + hi)
        if abs(t_new - t) <= 2.0 * _EPS * abs(t):
            return t_new
        t = t_new
    return hi


@njit(cache=True)
def slide_stop_time(k, s, fe, v0, xi0, w0, horizon):
    """First time in (0, horizon] at which a slide in direction s brings x_dot to zero; -1 if none.

    x_dot' is zero where u(t) = s N M / (c (M + m)); with u = R cos(omega t - phi)
    those times are analytic, x_dot is monotone between them, and a zero of
    x_dot is searched only on a stretch where s*x_dot falls from > 0 to <= 0.
    A slide starting from rest therefore never re-detects its own start.
    """
    omega = k[_OMEGA]
    xi_eq = fe / k[_C] + s * k[_XI_SLIDE]
    amp_a = xi0 - xi_eq
    amp_b = w0 / omega
    radius = math.hypot(amp_a, amp_b)
    u_crit = s * k[_A_SLIDE] * k[_M] / k[_C]
    t_prev = 0.0
    g_prev = s * v0
    period = _TWO_PI / omega
    t_a = np.inf
    t_b = np.inf
    if radius > 0.0 and abs(u_crit) <= radius:
        phi = math.atan2(amp_b, amp_a)
        beta = math.acos(min(1.0, max(-1.0, u_crit / radius)))
        t_a = ((phi + beta) % _TWO_PI) / omega
        t_b = ((phi - beta) % _TWO_PI) / omega
        if t_a <= 0.0:
            t_a += period
        if t_b <= 0.0:
            t_b += period
    while True:
        t_c = min(t_a, t_b)
        if t_c >= horizon:
            t_c = horizon
        v, _ = _slide_velocity(k, s, v0, amp_a, amp_b, t_c)
        g = s * v
        if g_prev > 0.0 and g <= 0.0:
            return _refine_stop(k, s, v0, amp_a, amp_b, t_prev, t_c)
        if t_c >= horizon:
            return -1.0
        if t_a <= t_b:
            t_a += period
        else:
            t_b += period
        t_prev = t_c
        g_prev = g


@njit(cache=True)
def stick_state(k, fe, xi0, w0, t):
    """Core position and rate (xi, xi_dot) a time t (s) into a stick from (xi0, w0)."""
    omega = k[_OMEGA_STICK]
    xi_eq = fe / k[_C]
    amp_a = xi0 - xi_eq
    amp_b = w0 / omega
    theta = omega * t
    sin_t = math.sin(theta)
    cos_t = math.cos(theta)
    return xi_eq + amp_a * cos_t + amp_b * sin_t, omega * (amp_b * cos_t - amp_a * sin_t)


@njit(cache=True)
def stick_exit_time(k, fe, xi0, w0):
    """Time (s) until |c xi - Fe| exceeds N in a stick from (xi0, w0); inf if it never does."""
    omega = k[_OMEGA_STICK]
    amp_a = xi0 - fe / k[_C]
    amp_b = w0 / omega
    radius = math.hypot(amp_a, amp_b)
    half_width = k[_U_STICK]
    # A core swing that exceeds N/c by no more than the threshold band only
    # grazes it at a turning point: no slip (as select_mode decides there).
    if radius <= half_width * (1.0 + THRESHOLD_RTOL):
        return np.inf
    alpha = math.acos(half_width / radius)
    # u = R cos(theta), theta = omega t - phi; |u| <= N/c while
    # (theta - alpha) mod pi lies in [0, pi - 2 alpha].
    phase = (-math.atan2(amp_b, amp_a) - alpha) % math.pi
    if phase > math.pi - alpha:
        phase -= math.pi
    return max(0.0, (math.pi - 2.0 * alpha - phase) / omega)


@njit(cache=True)
def _write_sample(out, j, x, v, xi, w, fe, friction, stuck):
    out[OUT_X, j] = x
    out[OUT_X_DOT, j] = v
    out[OUT_XI, j] = xi
    out[OUT_XI_DOT, j] = w
    out[OUT_FORCE, j] = fe
    out[OUT_FRICTION, j] = friction
    out[OUT_STUCK, j] = 1.0 if stuck else 0.0


@njit(cache=True)
def new_accumulators():
    """A zeroed accumulator array with the xi extremes at +inf / -inf (nothing seen yet)."""
    acc = np.zeros(N_ACC)
    acc[ACC_XI_MIN] = np.inf
    acc[ACC_XI_MAX] = -np.inf
    return acc


@njit(cache=True)
def _note_xi(acc, xi):
    if xi < acc[ACC_XI_MIN]:
        acc[ACC_XI_MIN] = xi
    if xi > acc[ACC_XI_MAX]:
        acc[ACC_XI_MAX] = xi


@njit(cache=True)
def _note_harmonic(acc, omega, xi_eq, amp_a, amp_b, dt):
    """The interior extremes of xi_eq + a cos(omega t) + b sin(omega t) on (0, dt) into acc."""
    radius = math.hypot(amp_a, amp_b)
    if not radius > 0.0:
        return
    theta = omega * dt
    phi = math.atan2(amp_b, amp_a)  # xi = xi_eq + radius cos(omega t - phi)
    if phi % _TWO_PI <= theta:
        _note_xi(acc, xi_eq + radius)
    if (phi + math.pi) % _TWO_PI <= theta:
        _note_xi(acc, xi_eq - radius)


@njit(cache=True)
def stop_level(k, d):
    """Position xi (m) of the stop on side d: +stop_forward for d = +1, -stop_backward for d = -1."""
    return k[K_STOP_FORWARD] if d > 0 else -k[K_STOP_BACKWARD]


@njit(cache=True)
def _level_time(omega, xi_eq, amp_a, amp_b, level, d, horizon):
    """First t in [0, horizon] (s) at which xi_eq + a cos(omega t) + b sin(omega t) reaches `level`
    moving in direction d (d xi_dot > 0); -1 if none.

    A level at (or beyond) the turning point the core swings towards is reached at most with zero
    speed, a graze: no crossing. A level at the opposite turning point is crossed just after it
    (a rebound lower than round-off of the swing still comes back to the stop).
    """
    radius = math.hypot(amp_a, amp_b)
    if not radius > 0.0:
        return -1.0
    ratio = (level - xi_eq) / radius
    if d * ratio >= 1.0 - STOP_GRAZE_RTOL:
        return -1.0
    beta = math.acos(max(-1.0, min(1.0, ratio)))
    phi = math.atan2(amp_b, amp_a)
    # xi = xi_eq + radius cos(theta), theta = omega t - phi; it crosses upward at theta = -beta.
    t = ((phi - d * beta) % _TWO_PI) / omega
    return t if t <= horizon else -1.0


@njit(cache=True)
def _stop_time(k, omega, xi_eq, amp_a, amp_b, horizon):
    """(t, d): the first impact of a harmonic core motion on a stop within [0, horizon] (s), d the
    side (+1 forward, -1 backward); (-1, 0) if none."""
    t_best = -1.0
    d_best = 0
    if k[K_STOP_FORWARD] > 0.0:
        t = _level_time(omega, xi_eq, amp_a, amp_b, k[K_STOP_FORWARD], 1.0, horizon)
        if t >= 0.0:
            t_best = t
            d_best = 1
    if k[K_STOP_BACKWARD] > 0.0:
        t = _level_time(omega, xi_eq, amp_a, amp_b, -k[K_STOP_BACKWARD], -1.0,
                        horizon if t_best < 0.0 else t_best)
        if t >= 0.0 and (t_best < 0.0 or t < t_best):
            t_best = t
            d_best = -1
    return t_best, d_best


@njit(cache=True)
def impact(k, v, w):
    """(x_dot+, xi_dot+, plastic) after the core hits a stop at relative speed w (see the module docstring).

    Newton's restitution xi_dot+ = -e xi_dot-, the momentum (M + m) x_dot + m xi_dot conserved (no
    impulsive friction); a rebound slower than the contact speed is taken as plastic (xi_dot+ = 0).
    """
    rebound = -k[K_RESTITUTION] * w
    plastic = abs(rebound) <= k[K_CONTACT_SPEED]
    if plastic:
        rebound = 0.0
    share = k[_m] / (k[_M] + k[_m])
    return v + share * (w - rebound), rebound, plastic


@njit(cache=True)
def _record_impact(k, acc, w, rebound):
    acc[ACC_IMPACTS] += 1.0
    acc[ACC_IMPACT_LOSS] += 0.5 * k[_M] * k[_m] / (k[_M] + k[_m]) * (w * w - rebound * rebound)


@njit(cache=True)
def _at_stop(k, v, xi, w, acc):
    """A core at (or by round-off past) a stop is put on it; moving into it, it rebounds (impact).

    Returns (x_dot, xi, xi_dot, d): d the side of the stop it is on (0: on none).
    """
    if k[K_STOP_FORWARD] > 0.0 and xi >= k[K_STOP_FORWARD]:
        d = 1
    elif k[K_STOP_BACKWARD] > 0.0 and xi <= -k[K_STOP_BACKWARD]:
        d = -1
    else:
        return v, xi, w, 0
    xi = stop_level(k, d)
    if d * w > 0.0:
        v_new, rebound, _ = impact(k, v, w)
        _record_impact(k, acc, w, rebound)
        v = v_new
        w = rebound
    return v, xi, w, d


@njit(cache=True)
def _presses(k, d, fe, v):
    """True when a core resting on stop d (force fe on it, N; housing velocity v) is pushed into it.

    d (Fe - c xi - m x'') > 0 with x'' the housing's acceleration in contact: -s N/(M+m) sliding
    in direction s, 0 sticking (the locked pair needs no friction).
    """
    if v > 0.0:
        housing = -k[_A_SLIDE]
    elif v < 0.0:
        housing = k[_A_SLIDE]
    else:
        housing = 0.0
    return d * (fe - k[_C] * stop_level(k, d) - k[_m] * housing) > 0.0


@njit(cache=True)
def _contact_mode(v):
    """Housing mode of the locked pair: slide in the direction of v, or stick."""
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    return 0


@njit(cache=True)
def run_pieces(k, x, v, xi, w, forces, durations, sample_t, out, acc):
    """Exact motion through consecutive constant-force pieces.

    forces (N) and durations (s) describe the pieces; sample_t are sorted
    offsets (s) from the start at which the state is written into the columns
    of out (N_OUT x len(sample_t)); offsets at or past the end get the final
    state. acc (N_ACC) is added to: distance (m), friction work N*int|x_dot| dt
    (J), solenoid work int Fe xi_dot dt (J), stuck time (s), on-time with
    Fe != 0 (s), and the xi extremes, impacts, contact time and impact loss.
    Returns (x, x_dot, xi, xi_dot, mode, number of events).
    """
    n_samples = sample_t.shape[0]
    c = k[_C]
    n = k[_N]
    stops = k[K_STOP_FORWARD] > 0.0 or k[K_STOP_BACKWARD] > 0.0
    j = 0
    t_start = 0.0
    x_begin = x
    mode = select_mode(k, v, xi, w, forces[0] if forces.shape[0] > 0 else 0.0)
    contact = 0
    n_events = 0
    zero_run = 0
    fe = 0.0
    _note_xi(acc, xi)
    for p in range(forces.shape[0]):
        fe = forces[p]
        remaining = durations[p]
        if remaining <= 0.0:
            continue
        if fe != 0.0:
            acc[ACC_ON_TIME] += remaining
        if stops:
            v, xi, w, on_stop = _at_stop(k, v, xi, w, acc)
            contact = on_stop if on_stop != 0 and w == 0.0 and _presses(k, on_stop, fe, v) else 0
        if contact != 0:
            mode = _contact_mode(v)
        else:
            mode = select_mode(k, v, xi, w, fe)
        while True:
            hit = 0
            if contact != 0:
                # Core resting on the stop: the pair slides to rest or sticks; the force is constant
                # over the piece, so the contact can only end where the housing comes to rest.
                level = stop_level(k, contact)
                if v != 0.0:
                    s = 1.0 if v > 0.0 else -1.0
                    decel = k[_A_SLIDE]
                    t_rest = abs(v) / decel if decel > 0.0 else np.inf
                    ends_piece = t_rest >= remaining
                    dt = remaining if ends_piece else t_rest
                    t_end = t_start + dt
                    while j < n_samples and sample_t[j] < t_end:
                        tau = max(0.0, sample_t[j] - t_start)
                        _write_sample(out, j, x + v * tau - 0.5 * s * decel * tau * tau, v - s * decel * tau,
                                      level, 0.0, fe, -n * s, False)
                        j += 1
                    x_new = x + v * dt - 0.5 * s * decel * dt * dt
                    acc[ACC_FRICTION_WORK] += n * abs(x_new - x)
                    x = x_new
                    if ends_piece:
                        v = v - s * decel * dt
                        if s * v < 0.0:
                            v = 0.0
                    else:
                        v = 0.0
                else:
                    ends_piece = True
                    dt = remaining
                    t_end = t_start + dt
                    while j < n_samples and sample_t[j] < t_end:
                        _write_sample(out, j, x, 0.0, level, 0.0, fe, 0.0, True)
                        j += 1
                    acc[ACC_STUCK_TIME] += dt
                acc[ACC_CONTACT_TIME] += dt
                if ends_piece:
                    t_start += remaining
                    break
                t_start = t_end
                remaining -= dt
                # The housing has come to rest: still pressed without the sliding pair's deceleration?
                if _presses(k, contact, fe, 0.0):
                    mode = 0
                else:
                    contact = 0
                    mode = select_mode(k, 0.0, xi, 0.0, fe)
            elif mode == 0:
                t_event = stick_exit_time(k, fe, xi, w)
                ends_piece = t_event >= remaining
                dt = remaining if ends_piece else t_event
                omega_stick = k[_OMEGA_STICK]
                if stops:
                    t_hit, d_hit = _stop_time(k, omega_stick, fe / c, xi - fe / c, w / omega_stick, dt)
                    if t_hit >= 0.0:
                        dt = t_hit
                        ends_piece = False
                        hit = d_hit
                t_end = t_start + dt
                while j < n_samples and sample_t[j] < t_end:
                    tau = max(0.0, sample_t[j] - t_start)
                    xi_j, w_j = stick_state(k, fe, xi, w, tau)
                    _write_sample(out, j, x, 0.0, xi_j, w_j, fe, -(c * xi_j - fe), True)
                    j += 1
                _note_harmonic(acc, omega_stick, fe / c, xi - fe / c, w / omega_stick, dt)
                xi_new, w_new = stick_state(k, fe, xi, w, dt)
                acc[ACC_SOLENOID_WORK] += fe * (xi_new - xi)
                acc[ACC_STUCK_TIME] += dt
                v = 0.0
                xi = xi_new
                w = w_new
                if ends_piece:
                    t_start += remaining
                    break
                t_start = t_end
                remaining -= dt
                if hit == 0:
                    # The stick ends with |c xi - Fe| = N and growing (not
                    # grazing, see stick_exit_time), so xi_dot has the sign of
                    # c xi - Fe: slip in that direction.
                    if w != 0.0:
                        mode = 1 if w > 0.0 else -1
                    else:
                        mode = 1 if c * xi - fe > 0.0 else -1
            else:
                t_event = slide_stop_time(k, mode, fe, v, xi, w, remaining)
                ends_piece = t_event < 0.0
                dt = remaining if ends_piece else t_event
                if stops:
                    omega = k[_OMEGA]
                    xi_eq = fe / c + mode * k[_XI_SLIDE]
                    t_hit, d_hit = _stop_time(k, omega, xi_eq, xi - xi_eq, w / omega, dt)
                    if t_hit >= 0.0:
                        dt = t_hit
                        ends_piece = False
                        hit = d_hit
                    _note_harmonic(acc, omega, xi_eq, xi - xi_eq, w / omega, dt)
                else:
                    xi_eq = fe / c + mode * k[_XI_SLIDE]
                    _note_harmonic(acc, k[_OMEGA], xi_eq, xi - xi_eq, w / k[_OMEGA], dt)
                t_end = t_start + dt
                while j < n_samples and sample_t[j] < t_end:
                    tau = max(0.0, sample_t[j] - t_start)
                    x_j, v_j, xi_j, w_j = slide_state(k, mode, fe, x, v, xi, w, tau)
                    _write_sample(out, j, x_j, v_j, xi_j, w_j, fe, -n * mode, False)
                    j += 1
                x_new, v_new, xi_new, w_new = slide_state(k, mode, fe, x, v, xi, w, dt)
                acc[ACC_FRICTION_WORK] += n * abs(x_new - x)
                acc[ACC_SOLENOID_WORK] += fe * (xi_new - xi)
                x = x_new
                xi = xi_new
                w = w_new
                if ends_piece:
                    v = v_new
                    if mode * v < 0.0:
                        if n > 0.0:
                            # A slide that began at the threshold can carry a
                            # roundoff-sized x_dot of the wrong sign for an instant.
                            v = 0.0
                        else:
                            # Without friction the direction is bookkeeping only.
                            mode = -mode
                    t_start += remaining
                    break
                t_start = t_end
                remaining -= dt
                if hit == 0:
                    v = 0.0
                    mode = select_mode(k, 0.0, xi, w, fe)
                else:
                    v = v_new
            if hit != 0:
                # The core reaches a stop: rebound, or rest on it if pressed and slow.
                xi = stop_level(k, hit)
                v_new, rebound, plastic = impact(k, v, w)
                _record_impact(k, acc, w, rebound)
                v = v_new
                w = rebound
                if plastic and _presses(k, hit, fe, v):
                    contact = hit
                    mode = _contact_mode(v)
                else:
                    mode = select_mode(k, v, xi, w, fe)
            _note_xi(acc, xi)
            n_events += 1
            if dt == 0.0:
                zero_run += 1
                if zero_run > MAX_ZERO_SEGMENTS:
                    raise RuntimeError('capsule model: no progress at a mode switch (inconsistent event logic)')
            else:
                zero_run = 0
        _note_xi(acc, xi)
    while j < n_samples:
        if contact != 0:
            _write_sample(out, j, x, v, xi, w, fe, -n * mode, mode == 0)
        else:
            stuck = mode == 0
            friction = -(c * xi - fe) if stuck else -n * mode
            _write_sample(out, j, x, v, xi, w, fe, friction, stuck)
        j += 1
    acc[ACC_DISTANCE] += x - x_begin
    return x, v, xi, w, mode, n_events


# --- The integrator of the electromechanical model (where no closed form exists) -------------
#
# The model (see capsubot_sim.model.params): the normalised coil current i
# follows coil_time_constant * di/dt = u - i with u = U / nominal_voltage
# piecewise constant, so within a piece i(t) = u + (i0 - u) exp(-t / tau) is
# exact; the force on the core is
#
#     Fe = F0 * sign(i) |i|**force_exponent * G(xi),  G = 1 + force_gradient * xi or (g0 / (g0 - xi))**2,
#
# and the mechanics are eqs. (1)-(5) with that force: sliding in direction s,
# M x'' = c xi - Fe - s N and m (x'' + xi'') = Fe - c xi; sticking, x' = 0,
# m xi'' = Fe - c xi while |c xi - Fe| <= N; resting on a stop, xi' = 0 and
# x'' = -s N / (M + m) or 0 (see the module docstring). With a gap-dependent
# inductance (back-EMF) the current is integrated as a state of its own:
# tau(xi) di/dt = u - i - i tau'(xi) xi_dot.
#
# Integration: the 5th-order Dormand-Prince formula (the one scipy's RK45
# advances with) at fixed steps on a grid that depends only on the piece, not
# on the state: `steps_per_period` steps per natural period 2 pi / omega_max
# (omega_max from the stiffest spring the force law can give over the
# stroke), and after a change of the drive, while i is far from u, shorter
# steps (equal local error of the coil transient and of the mechanics; see
# _next_grid_point; with back-EMF the grid follows the current of the coil
# with its inductance at xi = 0, and the step is kept within the stability
# limit of the current's own decay, see mechanical_step).
# Events (slide to rest, stick to slip, a stop reached, a resting core
# released) are located inside a step by safeguarded Newton on the event
# function of the Runge-Kutta step itself, to machine precision in time,
# and the integration goes on from the event to the same grid point; so the
# map from initial state to final state is continuous, which the Newton
# search of the periodic orbit needs. The error falls as
# steps_per_period**-5; at the default 60 steps per natural period the
# average velocity is within 1e-6 relative of the converged value (about
# 3e-7 at worst, 1e-8 typical), checked against a 4x finer step and scipy's
# DOP853 with events in the tests and bench/bench_model_family.py; with end
# stops and the gap law within 1e-8 of F0 omega / c (tests: fixed_step.py).
# The gap law's higher derivatives grow as the residual gap g0 - s2 closes:
# below about a tenth of g0 raise steps_per_period (a 0.35 mm residual of a
# 5 mm gap: 2e-6 of F0 omega / c over three periods at 60 steps, 54x less at
# 120).
#
# The state is (x, x_dot, xi, xi_dot, W) with W the solenoid work integral
# int Fe xi_dot dt; the current is exact and carried separately (a sixth
# component of the state with back-EMF).

DEFAULT_STEPS_PER_PERIOD = 60.0
# A last step of a piece shorter than this share of the step is merged into the one before.
_MERGE_SHARE = 0.25
# With back-EMF, the step is at most this many (effective) coil time constants: inside the
# real stability interval of the Dormand-Prince formula (about 3.3) with a margin.
_COIL_STABLE_STEPS = 2.0

# Events of the integrator: the mode's own (slide to rest, stick to slip; for a core on a
# stop: the pair's slide to rest), a stop reached, a resting core released.
EV_MODE, EV_STOP_FORWARD, EV_STOP_BACKWARD, EV_RELEASE = 0, 1, 2, 3

# Dormand-Prince 5(4) tableau (Dormand & Prince 1980), the 5th-order weights.
_C2, _C3, _C4, _C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63, _A64, _A65 = (9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0,
                                -5103.0 / 18656.0)
_B1, _B3, _B4, _B5, _B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0


@njit(cache=True)
def coil_current(k, u, i0, t):
    """Normalised coil current a time t (s) into a piece of drive u that began at current i0
    (constant inductance; with back-EMF the current of the grid, see mechanical_step)."""
    tau = k[K_COIL_TAU]
    if tau > 0.0:
        return u + (i0 - u) * math.exp(-t / tau)
    return u


@njit(cache=True)
def force_law(k, i):
    """F0 sign(i) |i|**force_exponent (N): the force at xi = 0 for the normalised current i."""
    n = k[K_EXPONENT]
    if n == 1.0:
        return k[K_F0] * i
    if i == 0.0:
        return 0.0
    magnitude = abs(i) ** n
    return k[K_F0] * (magnitude if i > 0.0 else -magnitude)


@njit(cache=True)
def _force_law_rate(k, i, di):
    """Time derivative of force_law for di = di/dt (N/s)."""
    n = k[K_EXPONENT]
    if n == 1.0:
        return k[K_F0] * di
    if i == 0.0:
        return 0.0
    return k[K_F0] * n * abs(i) ** (n - 1.0) * di


@njit(cache=True)
def _gap(k, xi):
    """Air gap g0 - xi (m), kept at least half the residual gap at the forward stop: a bound the
    motion never passes (the stop comes first), which keeps Runge-Kutta stages past it finite."""
    g0 = k[K_AIR_GAP]
    return max(g0 - xi, 0.5 * (g0 - k[K_STOP_FORWARD]))


@njit(cache=True)
def gap_shape(k, xi):
    """G(xi) of Fe = force_law(i) G(xi): 1 + force_gradient xi, or (g0 / (g0 - xi))^2 with an air gap."""
    g0 = k[K_AIR_GAP]
    if g0 > 0.0:
        ratio = g0 / _gap(k, xi)
        return ratio * ratio
    return 1.0 + k[K_GRADIENT] * xi


@njit(cache=True)
def _gap_shape_slope(k, xi):
    """dG/dxi (1/m)."""
    g0 = k[K_AIR_GAP]
    if g0 > 0.0:
        gap = _gap(k, xi)
        return 2.0 * g0 * g0 / (gap * gap * gap)
    return k[K_GRADIENT]


@njit(cache=True)
def coil_tau(k, xi):
    """L(xi)/R (s): coil_time_constant (1 - beta + beta g0 / (g0 - xi)), beta the gap share."""
    beta = k[K_GAP_SHARE]
    if beta > 0.0:
        return k[K_COIL_TAU] * (1.0 - beta + beta * k[K_AIR_GAP] / _gap(k, xi))
    return k[K_COIL_TAU]


@njit(cache=True)
def _coil_tau_slope(k, xi):
    """d(L/R)/dxi (s/m)."""
    gap = _gap(k, xi)
    return k[K_COIL_TAU] * k[K_GAP_SHARE] * k[K_AIR_GAP] / (gap * gap)


@njit(cache=True)
def _back_emf_rate(k, u, i, xi, w):
    """di/dt (1/s) of tau(xi) di/dt = u - i - i tau'(xi) xi_dot (the flux-linkage form, see params)."""
    return (u - i - i * _coil_tau_slope(k, xi) * w) / coil_tau(k, xi)


@njit(cache=True)
def _current_and_rate(k, u, i0, t, xi, w, cur):
    """(i, di/dt) a time t into a piece: exact without back-EMF, else the state's current `cur`."""
    if k[K_GAP_SHARE] > 0.0:
        return cur, _back_emf_rate(k, u, cur, xi, w)
    i = coil_current(k, u, i0, t)
    tau = k[K_COIL_TAU]
    return i, ((u - i) / tau if tau > 0.0 else 0.0)


@njit(cache=True)
def solenoid_force(k, u, i0, t, xi):
    """Fe (N) a time t into a piece (drive u, starting current i0) with the core at xi (m)."""
    return force_law(k, coil_current(k, u, i0, t)) * gap_shape(k, xi)


@njit(cache=True)
def _force_rate_at(k, i, di, xi, w):
    """dFe/dt (N/s) for the current i changing at di and the core at xi moving at w."""
    return _force_law_rate(k, i, di) * gap_shape(k, xi) + force_law(k, i) * _gap_shape_slope(k, xi) * w


@njit(cache=True)
def _force_rate(k, u, i0, t, xi, w):
    """dFe/dt (N/s) along the motion (core rate w), the current without back-EMF."""
    i = coil_current(k, u, i0, t)
    tau = k[K_COIL_TAU]
    di = (u - i) / tau if tau > 0.0 else 0.0
    return _force_rate_at(k, i, di, xi, w)


@njit(cache=True)
def _stage_currents(k, u, i0, t, h):
    """The coil current at the six stage times of a step of length h from t (into a piece)."""
    tau = k[K_COIL_TAU]
    if not tau > 0.0:
        return u, u, u, u, u, u
    d = (i0 - u) * math.exp(-t / tau)
    return (u + d, u + d * math.exp(-_C2 * h / tau), u + d * math.exp(-_C3 * h / tau),
            u + d * math.exp(-_C4 * h / tau), u + d * math.exp(-_C5 * h / tau), u + d * math.exp(-h / tau))


@njit(cache=True)
def _derivatives(k, mode, contact, current, xi, w):
    """(x_dot', xi_dot', W') for the coil current `current`, in a mode (+1/-1 slide, 0 stick).

    x' = x_dot and xi' = xi_dot need no evaluation; in a stick x_dot' = 0; with the core
    resting on a stop (contact != 0) xi_dot' = 0 and the pair slides to rest or sticks.
    """
    if contact != 0:
        return -mode * k[K_A_SLIDE], 0.0, 0.0
    fe = force_law(k, current) * gap_shape(k, xi)
    spring = k[K_C] * xi
    core = (fe - spring) / k[K_SMALL_M]
    if mode == 0:
        return 0.0, core, fe * w
    a = (spring - fe - mode * k[K_N]) / k[K_M]
    return a, core - a, fe * w


@njit(cache=True)
def _rk_step(k, mode, contact, i1, i2, i3, i4, i5, i6, x, v, xi, w, work, h):
    """One Dormand-Prince step of length h (s) with the coil current i1..i6 at its stage times."""
    a1, b1, e1 = _derivatives(k, mode, contact, i1, xi, w)
    v1, w1 = v, w
    xi2 = xi + h * _A21 * w1
    w2 = w + h * _A21 * b1
    a2, b2, e2 = _derivatives(k, mode, contact, i2, xi2, w2)
    v3 = v + h * (_A31 * a1 + _A32 * a2)
    xi3 = xi + h * (_A31 * w1 + _A32 * w2)
    w3 = w + h * (_A31 * b1 + _A32 * b2)
    a3, b3, e3 = _derivatives(k, mode, contact, i3, xi3, w3)
    v4 = v + h * (_A41 * a1 + _A42 * a2 + _A43 * a3)
    xi4 = xi + h * (_A41 * w1 + _A42 * w2 + _A43 * w3)
    w4 = w + h * (_A41 * b1 + _A42 * b2 + _A43 * b3)
    a4, b4, e4 = _derivatives(k, mode, contact, i4, xi4, w4)
    v5 = v + h * (_A51 * a1 + _A52 * a2 + _A53 * a3 + _A54 * a4)
    xi5 = xi + h * (_A51 * w1 + _A52 * w2 + _A53 * w3 + _A54 * w4)
    w5 = w + h * (_A51 * b1 + _A52 * b2 + _A53 * b3 + _A54 * b4)
    a5, b5, e5 = _derivatives(k, mode, contact, i5, xi5, w5)
    v6 = v + h * (_A61 * a1 + _A62 * a2 + _A63 * a3 + _A64 * a4 + _A65 * a5)
    xi6 = xi + h * (_A61 * w1 + _A62 * w2 + _A63 * w3 + _A64 * w4 + _A65 * w5)
    w6 = w + h * (_A61 * b1 + _A62 * b2 + _A63 * b3 + _A64 * b4 + _A65 * b5)
    a6, b6, e6 = _derivatives(k, mode, contact, i6, xi6, w6)
    xi_new = xi + h * (_B1 * w1 + _B3 * w3 + _B4 * w4 + _B5 * w5 + _B6 * w6)
    w_new = w + h * (_B1 * b1 + _B3 * b3 + _B4 * b4 + _B5 * b5 + _B6 * b6)
    work_new = work + h * (_B1 * e1 + _B3 * e3 + _B4 * e4 + _B5 * e5 + _B6 * e6)
    if mode == 0:
        return x, 0.0, xi_new, w_new, work_new
    x_new = x + h * (_B1 * v1 + _B3 * v3 + _B4 * v4 + _B5 * v5 + _B6 * v6)
    v_new = v + h * (_B1 * a1 + _B3 * a3 + _B4 * a4 + _B5 * a5 + _B6 * a6)
    return x_new, v_new, xi_new, w_new, work_new


@njit(cache=True)
def _rk_step_coupled(k, mode, contact, u, x, v, xi, w, work, cur, h):
    """One Dormand-Prince step of length h (s) with the coil current a state (back-EMF)."""
    a1, b1, e1 = _derivatives(k, mode, contact, cur, xi, w)
    c1 = _back_emf_rate(k, u, cur, xi, w)
    v1, w1 = v, w
    xi2 = xi + h * _A21 * w1
    w2 = w + h * _A21 * b1
    i2 = cur + h * _A21 * c1
    a2, b2, e2 = _derivatives(k, mode, contact, i2, xi2, w2)
    c2 = _back_emf_rate(k, u, i2, xi2, w2)
    v3 = v + h * (_A31 * a1 + _A32 * a2)
    xi3 = xi + h * (_A31 * w1 + _A32 * w2)
    w3 = w + h * (_A31 * b1 + _A32 * b2)
    i3 = cur + h * (_A31 * c1 + _A32 * c2)
    a3, b3, e3 = _derivatives(k, mode, contact, i3, xi3, w3)
    c3 = _back_emf_rate(k, u, i3, xi3, w3)
    v4 = v + h * (_A41 * a1 + _A42 * a2 + _A43 * a3)
    xi4 = xi + h * (_A41 * w1 + _A42 * w2 + _A43 * w3)
    w4 = w + h * (_A41 * b1 + _A42 * b2 + _A43 * b3)
    i4 = cur + h * (_A41 * c1 + _A42 * c2 + _A43 * c3)
    a4, b4, e4 = _derivatives(k, mode, contact, i4, xi4, w4)
    c4 = _back_emf_rate(k, u, i4, xi4, w4)
    v5 = v + h * (_A51 * a1 + _A52 * a2 + _A53 * a3 + _A54 * a4)
    xi5 = xi + h * (_A51 * w1 + _A52 * w2 + _A53 * w3 + _A54 * w4)
    w5 = w + h * (_A51 * b1 + _A52 * b2 + _A53 * b3 + _A54 * b4)
    i5 = cur + h * (_A51 * c1 + _A52 * c2 + _A53 * c3 + _A54 * c4)
    a5, b5, e5 = _derivatives(k, mode, contact, i5, xi5, w5)
    c5 = _back_emf_rate(k, u, i5, xi5, w5)
    v6 = v + h * (_A61 * a1 + _A62 * a2 + _A63 * a3 + _A64 * a4 + _A65 * a5)
    xi6 = xi + h * (_A61 * w1 + _A62 * w2 + _A63 * w3 + _A64 * w4 + _A65 * w5)
    w6 = w + h * (_A61 * b1 + _A62 * b2 + _A63 * b3 + _A64 * b4 + _A65 * b5)
    i6 = cur + h * (_A61 * c1 + _A62 * c2 + _A63 * c3 + _A64 * c4 + _A65 * c5)
    a6, b6, e6 = _derivatives(k, mode, contact, i6, xi6, w6)
    c6 = _back_emf_rate(k, u, i6, xi6, w6)
    xi_new = xi + h * (_B1 * w1 + _B3 * w3 + _B4 * w4 + _B5 * w5 + _B6 * w6)
    w_new = w + h * (_B1 * b1 + _B3 * b3 + _B4 * b4 + _B5 * b5 + _B6 * b6)
    work_new = work + h * (_B1 * e1 + _B3 * e3 + _B4 * e4 + _B5 * e5 + _B6 * e6)
    cur_new = cur + h * (_B1 * c1 + _B3 * c3 + _B4 * c4 + _B5 * c5 + _B6 * c6)
    if mode == 0:
        return x, 0.0, xi_new, w_new, work_new, cur_new
    x_new = x + h * (_B1 * v1 + _B3 * v3 + _B4 * v4 + _B5 * v5 + _B6 * v6)
    v_new = v + h * (_B1 * a1 + _B3 * a3 + _B4 * a4 + _B5 * a5 + _B6 * a6)
    return x_new, v_new, xi_new, w_new, work_new, cur_new


@njit(cache=True)
def _step(k, mode, contact, u, i0, t, x, v, xi, w, work, cur, h):
    """One Dormand-Prince step of length h (s) from (t, state) in a piece of drive u begun at current
    i0; returns (x, x_dot, xi, xi_dot, W, current)."""
    if k[K_GAP_SHARE] > 0.0:
        return _rk_step_coupled(k, mode, contact, u, x, v, xi, w, work, cur, h)
    i1, i2, i3, i4, i5, i6 = _stage_currents(k, u, i0, t, h)
    x_n, v_n, xi_n, w_n, work_n = _rk_step(k, mode, contact, i1, i2, i3, i4, i5, i6, x, v, xi, w, work, h)
    return x_n, v_n, xi_n, w_n, work_n, i6


@njit(cache=True)
def _free_mode(k, u, i0, t, v, xi, w, cur):
    """Friction mode of the motion that follows a state (free core): +1/-1 slide, 0 stick (eq. 5)."""
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    n = k[K_N]
    i, di = _current_and_rate(k, u, i0, t, xi, w, cur)
    fe = force_law(k, i) * gap_shape(k, xi)
    spring = k[K_C] * xi
    f = spring - fe
    band = THRESHOLD_RTOL * (n + abs(fe) + abs(spring))
    if abs(f) > n + band:
        return 1 if f > 0.0 else -1
    if abs(f) < n - band:
        return 0
    # At the threshold: slip starts only if |c xi - Fe| is growing.
    rate = k[K_C] * w - _force_rate_at(k, i, di, xi, w)
    if f > 0.0:
        direction = 1
    elif f < 0.0:
        direction = -1
    elif rate > 0.0:
        direction = 1
    elif rate < 0.0:
        direction = -1
    else:
        return 0
    if direction * rate > 0.0:
        return direction
    return 0


@njit(cache=True)
def select_mode_integrator(k, u, i0, t, v, xi, w):
    """Mode of the motion that follows a state a time t into a piece: +1/-1 slide, 0 stick (eq. 5)."""
    return _free_mode(k, u, i0, t, v, xi, w, coil_current(k, u, i0, t))


@njit(cache=True)
def _force_at(k, u, i0, t, xi, cur):
    """Fe (N) a time t into a piece with the core at xi (the state's current with back-EMF)."""
    i, _ = _current_and_rate(k, u, i0, t, xi, 0.0, cur)
    return force_law(k, i) * gap_shape(k, xi)


@njit(cache=True)
def _event_function(k, kind, mode, contact, u, i0, t, v, xi, w, cur, sign_f):
    """(g, dg/dt) of an event; the event is g falling from > 0 to <= 0.

    EV_MODE: sliding in direction s, g = s x_dot (also for the pair on a stop); sticking,
    g = N - sign_f (c xi - Fe), the slip threshold on the side sign_f. EV_STOP_*: the distance
    to the stop. EV_RELEASE: d (Fe - c xi - m x''), how hard the resting core presses on stop d.
    """
    if kind == EV_STOP_FORWARD:
        return k[K_STOP_FORWARD] - xi, -w
    if kind == EV_STOP_BACKWARD:
        return k[K_STOP_BACKWARD] + xi, w
    if kind == EV_RELEASE:
        level = stop_level(k, contact)
        i, di = _current_and_rate(k, u, i0, t, level, 0.0, cur)
        shape = gap_shape(k, level)
        fe = force_law(k, i) * shape
        return (contact * (fe - k[K_C] * level + k[K_SMALL_M] * mode * k[K_A_SLIDE]),
                contact * _force_law_rate(k, i, di) * shape)
    if contact != 0:
        return mode * v, -k[K_A_SLIDE]
    i, di = _current_and_rate(k, u, i0, t, xi, w, cur)
    if mode != 0:
        a, _, _ = _derivatives(k, mode, 0, i, xi, w)
        return mode * v, mode * a
    fe = force_law(k, i) * gap_shape(k, xi)
    f = k[K_C] * xi - fe
    rate = k[K_C] * w - _force_rate_at(k, i, di, xi, w)
    return k[K_N] - sign_f * f, -sign_f * rate


@njit(cache=True)
def _locate_event(k, kind, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, h, sign_f):
    """(offset, state) of the first event of the step of length h from (t_base, state).

    The step ends with g <= 0 (or not finite). If g is not > 0 at the base (a
    mode entered at its threshold, a core leaving a stop), a point with g > 0
    is looked for first (halving towards the base); if there is none the
    event is at once (offset 0). The offset is found to machine precision by
    safeguarded Newton on g of the Runge-Kutta step itself; the state
    returned (x, x_dot, xi, xi_dot, W, current) has g <= 0.
    """
    g_lo, _ = _event_function(k, kind, mode, contact, u, i0, t_base, v, xi, w, cur, sign_f)
    lo = 0.0
    hi = h
    if not g_lo > 0.0:
        found = False
        trial = 0.5 * h
        for _ in range(40):
            trial_state = _step(k, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, trial)
            g_trial, _ = _event_function(k, kind, mode, contact, u, i0, t_base + trial, trial_state[1],
                                         trial_state[2], trial_state[3], trial_state[5], sign_f)
            if g_trial > 0.0:
                found = True
                break
            hi = trial
            trial *= 0.5
        if not found:
            return 0.0, x, v, xi, w, work, cur
        lo = trial
        g_lo = g_trial
    best = _step(k, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, hi)
    g_hi, _ = _event_function(k, kind, mode, contact, u, i0, t_base + hi, best[1], best[2], best[3], best[5],
                              sign_f)
    if g_hi == 0.0:
        return hi, best[0], best[1], best[2], best[3], best[4], best[5]
    if g_hi < 0.0:
        t = lo + (hi - lo) * g_lo / (g_lo - g_hi)
    else:  # not finite (a stage beyond the model's range): bisect
        t = 0.5 * (lo + hi)
    for _ in range(100):
        trial_state = _step(k, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, t)
        g, dg = _event_function(k, kind, mode, contact, u, i0, t_base + t, trial_state[1], trial_state[2],
                                trial_state[3], trial_state[5], sign_f)
        if g > 0.0:
            lo = t
        else:
            hi = t
            best = trial_state
            if g == 0.0:
                break
        if hi - lo <= 4.0 * _EPS * (t_base + hi):
            break
        t_new = t - g / dg if dg != 0.0 else 0.5 * (lo + hi)
        if not (lo < t_new < hi):
            t_new = 0.5 * (lo + hi)
        if t_new == t:
            break
        t = t_new
    return hi, best[0], best[1], best[2], best[3], best[4], best[5]


@njit(cache=True)
def _hermite_extremum(g0, g1, d0, d1):
    """(s, p(s)) at the stationary point in [0, 1] of the cubic Hermite p with p(0) = g0, p(1) = g1,
    p'(0) = d0, p'(1) = d1 (the one where p' changes sign from that of d0)."""
    qa = 6.0 * g0 + 3.0 * d0 - 6.0 * g1 + 3.0 * d1  # p'(s) = qa s^2 + qb s + d0
    qb = -6.0 * g0 - 4.0 * d0 + 6.0 * g1 - 2.0 * d1
    if qa != 0.0:
        disc = max(qb * qb - 4.0 * qa * d0, 0.0)
        s = (-qb + math.sqrt(disc)) / (2.0 * qa)
        if not (0.0 < s < 1.0):
            s = (-qb - math.sqrt(disc)) / (2.0 * qa)
    else:
        s = -d0 / qb if qb != 0.0 else 0.5
    s = min(max(s, 0.0), 1.0)
    p = (g0 * (2.0 * s ** 3 - 3.0 * s ** 2 + 1.0) + d0 * (s ** 3 - 2.0 * s ** 2 + s)
         + g1 * (-2.0 * s ** 3 + 3.0 * s ** 2) + d1 * (s ** 3 - s ** 2))
    return s, p


@njit(cache=True)
def _hidden_event(k, kind, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, h, v_n, xi_n, w_n, cur_n,
                  sign_f):
    """Offset (s) of an event inside a step whose ends both have g > 0, or -1 when there is none.

    g (see _event_function) can dip to <= 0 and come back within one step: a
    slide that stops and is pushed on within the step, a stick whose
    |c xi - Fe| touches N between grid points, a core that reaches a stop and
    would swing back. That needs a minimum of g
    inside (dg/dt < 0 at the start, > 0 at the end). A cubic Hermite model of
    g over the step rules most such minima out at once; the others are
    located (regula falsi on dg/dt of the Runge-Kutta step) and g evaluated
    there. The event then lies in (0, offset].
    """
    g0, r0 = _event_function(k, kind, mode, contact, u, i0, t_base, v, xi, w, cur, sign_f)
    g1, r1 = _event_function(k, kind, mode, contact, u, i0, t_base + h, v_n, xi_n, w_n, cur_n, sign_f)
    if not (r0 < 0.0 < r1 and g0 > 0.0 and g1 > 0.0):
        return -1.0
    # Hermite cubic p(s), s in [0, 1]: p(0) = g0, p(1) = g1, p'(0) = h r0, p'(1) = h r1.
    s_min, p_min = _hermite_extremum(g0, g1, h * r0, h * r1)
    if p_min > 0.25 * min(g0, g1):
        return -1.0
    lo = 0.0
    hi = h
    r_lo = r0
    r_hi = r1
    t = s_min * h
    for _ in range(60):
        if not (lo < t < hi):
            t = 0.5 * (lo + hi)
        trial_state = _step(k, mode, contact, u, i0, t_base, x, v, xi, w, work, cur, t)
        g, r = _event_function(k, kind, mode, contact, u, i0, t_base + t, trial_state[1], trial_state[2],
                               trial_state[3], trial_state[5], sign_f)
        if g <= 0.0:
            return t
        if r < 0.0:
            lo = t
            r_lo = r
        else:
            hi = t
            r_hi = r
        if hi - lo <= 1e-9 * h:
            return -1.0
        t_new = lo + (hi - lo) * r_lo / (r_lo - r_hi)
        # Regula falsi, kept from stalling at one end.
        t = t_new if 0.05 * (hi - lo) < t_new - lo < 0.95 * (hi - lo) else 0.5 * (lo + hi)
    return -1.0


@njit(cache=True)
def mechanical_step(k, drives, i_start):
    """The integrator's step (s) away from coil transients: 2 pi / omega_max / steps_per_period.

    omega_max is the natural frequency with the stiffest effective spring
    c + F0 |i|**n max|G'(xi)| the drives (and the starting current) can give
    over the stroke (|force_gradient| for the linear law; at the forward stop
    for the gap law). With back-EMF the step also stays within
    _COIL_STABLE_STEPS of the shortest effective time constant of the
    current, tau(xi) / (1 + |tau'(xi)| |xi_dot|), with tau at the back stop
    (or tau (1 - beta) without one), tau' at the forward stop, and |xi_dot| at
    most sqrt(2 F_max (stroke) / m) + omega_max (stroke), F_max the force at
    the forward stop.
    """
    largest = abs(i_start)
    for p in range(drives.shape[0]):
        largest = max(largest, abs(drives[p]))
    force = abs(force_law(k, largest))
    if k[K_AIR_GAP] > 0.0:
        slope = _gap_shape_slope(k, k[K_STOP_FORWARD])
    else:
        slope = abs(k[K_GRADIENT])
    stiffness = k[K_C] + force * slope
    big_m = k[K_M]
    small_m = k[K_SMALL_M]
    omega_max = math.sqrt(stiffness * (big_m + small_m) / (big_m * small_m))
    h = _TWO_PI / omega_max / k[K_STEPS_PER_PERIOD]
    if k[K_GAP_SHARE] > 0.0:
        back = k[K_STOP_BACKWARD]
        tau_min = coil_tau(k, -back) if back > 0.0 else k[K_COIL_TAU] * (1.0 - k[K_GAP_SHARE])
        stroke = back + k[K_STOP_FORWARD] if back > 0.0 else k[K_AIR_GAP]
        speed = (math.sqrt(2.0 * force * gap_shape(k, k[K_STOP_FORWARD]) * stroke / small_m)
                 + omega_max * stroke)
        h = min(h, _COIL_STABLE_STEPS * tau_min / (1.0 + _coil_tau_slope(k, k[K_STOP_FORWARD]) * speed))
    return h


@njit(cache=True)
def _next_grid_point(k, u, i0, t, h_mech, duration):
    """(next grid point, coil still limits the step) after t in a piece of drive u, current i0 at its start.

    Three limits on the step: h_mech; in a coil transient, equal local error
    of the forcing's exponential and of the mechanics (h ~ tau_eff |u - i|^(-1/6));
    and for a force exponent n != 1, near i = 0 where |i|^n is not smooth,
    h ~ tau |i|^(1 - n/6) / |u - i| (the step shrinks with the time i takes
    to grow by itself, weighted by the force it gives). Once h_mech is the
    limit it stays so for the rest of the piece (|u - i| only falls).
    """
    h = h_mech
    coil_limits = False
    tau = k[K_COIL_TAU]
    if tau > 0.0:
        i = coil_current(k, u, i0, t)
        deviation = abs(u - i)
        if deviation > 0.0:
            exponent = k[K_EXPONENT]
            scale = _TWO_PI / k[K_STEPS_PER_PERIOD] * tau
            h_coil = scale / max(1.0, exponent) * deviation ** (-1.0 / 6.0)
            if exponent != 1.0:
                h_coil = min(h_coil, scale * abs(i) ** (1.0 - exponent / 6.0) / deviation)
            if h_coil < h:
                h = h_coil
                coil_limits = True
    h = max(h, _EPS * duration)
    t_next = t + h
    if t_next >= duration - _MERGE_SHARE * h:
        return duration, coil_limits
    return t_next, coil_limits


@njit(cache=True)
def _write_integrator_sample(k, out, j, x, v, xi, w, u, i0, t, mode, contact, cur):
    i = cur if k[K_GAP_SHARE] > 0.0 else coil_current(k, u, i0, t)
    fe = force_law(k, i) * gap_shape(k, xi)
    out[OUT_X, j] = x
    out[OUT_X_DOT, j] = v
    out[OUT_XI, j] = xi
    out[OUT_XI_DOT, j] = w
    out[OUT_FORCE, j] = fe
    if contact != 0:
        out[OUT_FRICTION, j] = -k[K_N] * mode
    else:
        out[OUT_FRICTION, j] = -(k[K_C] * xi - fe) if mode == 0 else -k[K_N] * mode
    out[OUT_STUCK, j] = 1.0 if mode == 0 else 0.0
    out[OUT_CURRENT, j] = i


@njit(cache=True)
def _note_step_extreme(acc, xi0, w0, xi1, w1, h):
    """An extremum of xi inside a step where xi_dot changes sign, from the cubic Hermite model."""
    if not w0 * w1 < 0.0:
        return
    _, extreme = _hermite_extremum(xi0, xi1, h * w0, h * w1)
    _note_xi(acc, extreme)


@njit(cache=True)
def integrate_pieces(k, x, v, xi, w, current, drives, durations, sample_t, out, acc):
    """Motion through consecutive pieces of constant drive u = U / nominal_voltage.

    As run_pieces, with drives instead of forces and the normalised
    coil current at the start; sample rows include OUT_CURRENT. Returns
    (x, x_dot, xi, xi_dot, current, mode, number of events).
    """
    return integrate_pieces_on_grid(k, x, v, xi, w, current, current, drives, durations, sample_t, out, acc)


@njit(cache=True)
def integrate_pieces_on_grid(k, x, v, xi, w, current, grid_current, drives, durations, sample_t, out, acc):
    """integrate_pieces with the step grid of a coil that starts at grid_current.

    Without back-EMF both currents are the same (the current is exact). With
    it the current is a state (starting at `current`) and the grid follows
    the exact current of the coil with its inductance at xi = 0 from
    grid_current: the Poincare map passes the periodic current of that coil,
    so that the grid, and with it the map's continuity, does not depend on
    the state.
    """
    n_samples = sample_t.shape[0]
    c = k[K_C]
    n = k[K_N]
    tau = k[K_COIL_TAU]
    coupled = k[K_GAP_SHARE] > 0.0
    stops = k[K_STOP_FORWARD] > 0.0 or k[K_STOP_BACKWARD] > 0.0
    x_begin = x
    work = 0.0
    h_mech = mechanical_step(k, drives, grid_current)
    j = 0
    t_piece = 0.0
    i_piece = grid_current
    cur = current
    u = drives[0] if drives.shape[0] > 0 else 0.0
    mode = _free_mode(k, u, i_piece, 0.0, v, xi, w, cur)
    contact = 0
    n_events = 0
    zero_run = 0
    _note_xi(acc, xi)
    for p in range(drives.shape[0]):
        u = drives[p]
        duration = durations[p]
        if duration <= 0.0:
            continue
        if u != 0.0:
            acc[ACC_ON_TIME] += duration
        if stops:
            v, xi, w, on_stop = _at_stop(k, v, xi, w, acc)
            contact = 0
            if on_stop != 0 and w == 0.0 and _presses(k, on_stop, _force_at(k, u, i_piece, 0.0, xi, cur), v):
                contact = on_stop
        if contact != 0:
            mode = _contact_mode(v)
        else:
            mode = _free_mode(k, u, i_piece, 0.0, v, xi, w, cur)
        t_base = 0.0
        t_next, coil_limits = _next_grid_point(k, u, i_piece, 0.0, h_mech, duration)
        # exp(-c h / tau) of the stage times, kept while the step length repeats
        h_factors = -1.0
        f2 = f3 = f4 = f5 = f6 = 1.0
        while True:
            h = t_next - t_base
            if coupled:
                x_n, v_n, xi_n, w_n, work_n, cur_n = _rk_step_coupled(k, mode, contact, u, x, v, xi, w, work,
                                                                      cur, h)
            elif tau > 0.0:
                if h != h_factors:
                    f2 = math.exp(-_C2 * h / tau)
                    f3 = math.exp(-_C3 * h / tau)
                    f4 = math.exp(-_C4 * h / tau)
                    f5 = math.exp(-_C5 * h / tau)
                    f6 = math.exp(-h / tau)
                    h_factors = h
                d = (i_piece - u) * math.exp(-t_base / tau)
                cur_n = u + d * f6
                x_n, v_n, xi_n, w_n, work_n = _rk_step(k, mode, contact, u + d, u + d * f2, u + d * f3,
                                                       u + d * f4, u + d * f5, cur_n, x, v, xi, w, work, h)
            else:
                cur_n = u
                x_n, v_n, xi_n, w_n, work_n = _rk_step(k, mode, contact, u, u, u, u, u, u, x, v, xi, w,
                                                       work, h)
            # The events of the step: the first one found, located.
            event_kind = -1
            sign_f = 0.0
            delta = h
            e_x, e_v, e_xi, e_w, e_work, e_cur = x_n, v_n, xi_n, w_n, work_n, cur_n
            # The mode's own event (slide to rest, stick to slip; the pair's slide to rest).
            h_event = -1.0
            mode_sign = 0.0
            if contact == 0:
                if mode != 0:
                    if mode * v_n <= 0.0:
                        h_event = h
                    else:
                        h_event = _hidden_event(k, EV_MODE, mode, 0, u, i_piece, t_base, x, v, xi, w, work, cur,
                                                h, v_n, xi_n, w_n, cur_n, 0.0)
                else:
                    fe = force_law(k, cur_n) * gap_shape(k, xi_n)
                    f = c * xi_n - fe
                    band = THRESHOLD_RTOL * (n + abs(fe) + abs(c * xi_n))
                    if abs(f) > n + band:
                        h_event = h
                        mode_sign = 1.0 if f > 0.0 else -1.0
                    else:
                        for side in (1.0, -1.0):
                            h_side = _hidden_event(k, EV_MODE, mode, 0, u, i_piece, t_base, x, v, xi, w, work,
                                                   cur, h, v_n, xi_n, w_n, cur_n, side)
                            if h_side > 0.0:
                                h_event = h_side
                                mode_sign = side
                                break
            elif mode != 0 and mode * v_n <= 0.0:
                h_event = h
            if h_event > 0.0:
                delta, e_x, e_v, e_xi, e_w, e_work, e_cur = _locate_event(
                    k, EV_MODE, mode, contact, u, i_piece, t_base, x, v, xi, w, work, cur, h_event, mode_sign)
                event_kind = EV_MODE
                sign_f = mode_sign
            # The stops (free core) or the release (core resting on a stop).
            for kind in (EV_STOP_FORWARD, EV_STOP_BACKWARD, EV_RELEASE):
                if kind == EV_RELEASE:
                    if contact == 0:
                        continue
                elif contact != 0 or not k[K_STOP_FORWARD if kind == EV_STOP_FORWARD else K_STOP_BACKWARD] > 0.0:
                    continue
                g_end, _ = _event_function(k, kind, mode, contact, u, i_piece, t_base + h, v_n, xi_n, w_n, cur_n,
                                           0.0)
                if not g_end > 0.0:
                    h_kind = h
                else:
                    h_kind = _hidden_event(k, kind, mode, contact, u, i_piece, t_base, x, v, xi, w, work, cur, h,
                                           v_n, xi_n, w_n, cur_n, 0.0)
                if h_kind > 0.0:
                    located = _locate_event(k, kind, mode, contact, u, i_piece, t_base, x, v, xi, w, work, cur,
                                            h_kind, 0.0)
                    if event_kind < 0 or located[0] < delta:
                        delta, e_x, e_v, e_xi, e_w, e_work, e_cur = located
                        event_kind = kind
            event = event_kind >= 0
            t_end = t_base + delta
            while j < n_samples and sample_t[j] < t_piece + t_end:
                offset = max(0.0, sample_t[j] - t_piece - t_base)
                x_s, v_s, xi_s, w_s, _, cur_s = _step(k, mode, contact, u, i_piece, t_base, x, v, xi, w, work,
                                                      cur, offset)
                _write_integrator_sample(k, out, j, x_s, v_s, xi_s, w_s, u, i_piece, t_base + offset, mode,
                                         contact, cur_s)
                j += 1
            if mode != 0:
                acc[ACC_FRICTION_WORK] += n * abs(e_x - x)
            else:
                acc[ACC_STUCK_TIME] += delta
            if contact != 0:
                acc[ACC_CONTACT_TIME] += delta
            if abs(e_xi) > acc[ACC_MAX_XI]:
                acc[ACC_MAX_XI] = abs(e_xi)
            _note_step_extreme(acc, xi, w, e_xi, e_w, delta)
            _note_xi(acc, e_xi)
            x, v, xi, w, work, cur = e_x, e_v, e_xi, e_w, e_work, e_cur
            if event:
                n_events += 1
                if delta == 0.0:
                    zero_run += 1
                    if zero_run > MAX_ZERO_SEGMENTS:
                        raise RuntimeError('capsule model: no progress at a mode switch (integrator)')
                else:
                    zero_run = 0
                if event_kind == EV_MODE:
                    if contact != 0:
                        v = 0.0
                        if _presses(k, contact, _force_at(k, u, i_piece, t_end, xi, cur), 0.0):
                            mode = 0
                        else:
                            contact = 0
                            mode = _free_mode(k, u, i_piece, t_end, 0.0, xi, 0.0, cur)
                    elif mode != 0:
                        v = 0.0
                        mode = _free_mode(k, u, i_piece, t_end, 0.0, xi, w, cur)
                    else:
                        mode = 1 if sign_f > 0.0 else -1
                elif event_kind == EV_RELEASE:
                    contact = 0
                    w = 0.0
                    mode = _free_mode(k, u, i_piece, t_end, v, xi, 0.0, cur)
                else:
                    side = 1 if event_kind == EV_STOP_FORWARD else -1
                    xi = stop_level(k, side)
                    v_new, rebound, plastic = impact(k, v, w)
                    _record_impact(k, acc, w, rebound)
                    v = v_new
                    w = rebound
                    if plastic and _presses(k, side, _force_at(k, u, i_piece, t_end, xi, cur), v):
                        contact = side
                        mode = _contact_mode(v)
                    else:
                        mode = _free_mode(k, u, i_piece, t_end, v, xi, w, cur)
                t_base = t_end
                if t_base < t_next:
                    continue
            else:
                zero_run = 0
            t_base = t_next
            if t_next >= duration:
                break
            if coil_limits:
                t_next, coil_limits = _next_grid_point(k, u, i_piece, t_next, h_mech, duration)
            else:
                t_next = duration if t_next + h_mech >= duration - _MERGE_SHARE * h_mech else t_next + h_mech
        t_piece += duration
        i_piece = coil_current(k, u, i_piece, duration)
    while j < n_samples:
        _write_integrator_sample(k, out, j, x, v, xi, w, u, i_piece, 0.0, mode, contact, cur)
        j += 1
    acc[ACC_DISTANCE] += x - x_begin
    acc[ACC_SOLENOID_WORK] += work
    return x, v, xi, w, cur if coupled else i_piece, mode, n_events


@njit(cache=True)
def periodic_current(k, drives, durations):
    """Normalised coil current at the start of a period on the periodic orbit of the coil equation."""
    tau = k[K_COIL_TAU]
    if not tau > 0.0:
        return drives[drives.shape[0] - 1]
    gain = 1.0
    offset = 0.0
    for p in range(drives.shape[0]):
        decay = math.exp(-durations[p] / tau)
        offset = drives[p] + (offset - drives[p]) * decay
        gain *= decay
    return offset / (1.0 - gain)


# --- Poincare map and steady states (both engines) ---------------------------------------------

@njit(cache=True)
def map_dimension(k):
    """Dimension of the Poincare map's state: (x_dot, xi, xi_dot), and the coil current with back-EMF."""
    return 4 if k[K_ENGINE] == ENGINE_INTEGRATOR and k[K_GAP_SHARE] > 0.0 else 3


@njit(cache=True)
def period_map(k, forces, durations, scales, s_in, s_out, acc, no_t, no_out):
    """Poincare map over one period on scaled (x_dot, xi, xi_dot); acc is reset and filled.

    forces: the pieces' forces (N), or with the integrator engine their drives
    u (the coil current then starts on its own periodic orbit; with back-EMF
    it is a fourth component of the state, see map_dimension).
    """
    for i in range(N_ACC):
        acc[i] = 0.0
    acc[ACC_XI_MIN] = np.inf
    acc[ACC_XI_MAX] = -np.inf
    if k[K_ENGINE] == ENGINE_INTEGRATOR:
        grid_current = periodic_current(k, forces, durations)
        current = s_in[3] * scales[3] if s_in.shape[0] > 3 else grid_current
        _, v, xi, w, current, _, _ = integrate_pieces_on_grid(k, 0.0, s_in[0] * scales[0], s_in[1] * scales[1],
                                                              s_in[2] * scales[2], current, grid_current, forces,
                                                              durations, no_t, no_out, acc)
        if s_out.shape[0] > 3:
            s_out[3] = current / scales[3]
    else:
        _, v, xi, w, _, _ = run_pieces(k, 0.0, s_in[0] * scales[0], s_in[1] * scales[1], s_in[2] * scales[2],
                                       forces, durations, no_t, no_out, acc)
    s_out[0] = v / scales[0]
    s_out[1] = xi / scales[1]
    s_out[2] = w / scales[2]


@njit(cache=True)
def _residual(image, s):
    """max |image - s| (scaled units; NaN propagates)."""
    r = 0.0
    for i in range(s.shape[0]):
        d = abs(image[i] - s[i])
        if not d <= r:
            r = d
    return r


@njit(cache=True)
def _jacobian(k, forces, durations, scales, s, p_s, jac, work_in, work_out, work_acc, no_t, no_out):
    """Forward-difference Jacobian of the scaled Poincare map at s (p_s = P(s))."""
    dim = s.shape[0]
    for i in range(dim):
        for q in range(dim):
            work_in[q] = s[q]
        step = FD_STEP * max(1.0, abs(s[i]))
        work_in[i] += step
        period_map(k, forces, durations, scales, work_in, work_out, work_acc, no_t, no_out)
        for q in range(dim):
            jac[q, i] = (work_out[q] - p_s[q]) / step


@njit(cache=True)
def _spectral_radius(jac):
    if not np.all(np.isfinite(jac)):
        return np.nan
    return np.max(np.abs(np.linalg.eigvals(jac.astype(np.complex128))))


@njit(cache=True)
def _newton(k, forces, durations, scales, s, p_s, tol, budget, jac, s_try, p_try, acc,
            work_in, work_out, work_acc, no_t, no_out):
    """Newton's method on P(s) - s from s (p_s = P(s) on entry), in place.

    Returns (converged, residual, periods simulated, Jacobian computed).
    """
    residual = _residual(p_s, s)
    periods = 0
    have_jac = False
    uphill = 0
    for _ in range(MAX_NEWTON):
        if residual <= tol:
            return True, residual, periods, have_jac
        if periods + 12 > budget:
            break
        _jacobian(k, forces, durations, scales, s, p_s, jac, work_in, work_out, work_acc, no_t, no_out)
        periods += 3
        have_jac = True
        system = jac - np.eye(s.shape[0])
        if not np.all(np.isfinite(system)) or abs(np.linalg.det(system)) < 1e-300:
            break
        delta = np.linalg.solve(system, s - p_s)
        # Backtrack until the residual falls. The map is only piecewise
        # smooth, so if it never does, take the shortest step anyway, but
        # only a few times in a row (a run of such steps can wander off).
        lam = 1.0
        for _ in range(8):
            for q in range(s.shape[0]):
                s_try[q] = s[q] + lam * delta[q]
            period_map(k, forces, durations, scales, s_try, p_try, acc, no_t, no_out)
            periods += 1
            r_try = _residual(p_try, s_try)
            if r_try < residual:
                break
            lam *= 0.5
        if r_try < residual:
            uphill = 0
        else:
            uphill += 1
            if uphill > MAX_UPHILL:
                break
        s[:] = s_try
        p_s[:] = p_try
        residual = r_try
    return residual <= tol, residual, periods, have_jac


@njit(cache=True)
def _mean_of_two_periods(acc, acc_prev):
    """acc becomes the per-period mean of two periods' accumulators (the extremes over both)."""
    for i in range(N_ACC):
        if i == ACC_XI_MIN:
            acc[i] = min(acc[i], acc_prev[i])
        elif i == ACC_XI_MAX or i == ACC_MAX_XI:
            acc[i] = max(acc[i], acc_prev[i])
        else:
            acc[i] = 0.5 * (acc[i] + acc_prev[i])


@njit(cache=True)
def steady_orbit(k, forces, durations, period, scales, s0, n_pre, tol, max_periods,
                 orbit, acc_out):
    """Periodic orbit of the Poincare map: Newton, alternating with stretches of plain iteration.

    From s0 (after n_pre plain periods) Newton's method is tried; when it
    fails, or finds an orbit the motion does not settle on (Jacobian spectral
    radius > 1), the map is iterated plainly from the last state the plain
    iteration reached (as the real motion would evolve) for a growing
    stretch, and Newton is tried again from there. The plain iteration
    itself also counts as converged once a period changes the state by at
    most tol, and detects a cycle of two periods.

    s0 and orbit are scaled (x_dot, xi, xi_dot[, current]); residual is the max-norm of
    P(orbit) - orbit in those units. acc_out gets the accumulators over one
    period of the returned orbit (per-period means for a period-2 cycle).
    Returns (velocity m/s, residual, method, periods simulated, spectral
    radius of the map Jacobian at the orbit).
    """
    no_t = np.empty(0)
    no_out = np.empty((N_OUT, 0))
    dim = s0.shape[0]
    s = s0.copy()
    p_s = np.empty(dim)
    s_try = np.empty(dim)
    p_try = np.empty(dim)
    acc = np.empty(N_ACC)
    acc_prev = np.empty(N_ACC)
    work_in = np.empty(dim)
    work_out = np.empty(dim)
    work_acc = np.empty(N_ACC)
    jac = np.empty((dim, dim))
    origin = np.zeros(dim)
    plain = s0.copy()  # where plain iteration has got to
    plain_prev = s0.copy()
    periods = 0
    for _ in range(min(n_pre, max_periods - 1)):
        period_map(k, forces, durations, scales, plain, p_s, acc, no_t, no_out)
        periods += 1
        plain[:] = p_s
    method = METHOD_NONE
    multiplier = np.nan
    residual = np.inf
    stretch = ITERATION_STRETCH
    first_plain = True
    diverged = False
    while periods < max_periods:
        # Newton from where the plain iteration is.
        s[:] = plain
        period_map(k, forces, durations, scales, s, p_s, acc, no_t, no_out)
        periods += 1
        converged, residual, used, have_jac = _newton(k, forces, durations, scales, s, p_s, tol,
                                                      max_periods - periods, jac, s_try, p_try, acc,
                                                      work_in, work_out, work_acc, no_t, no_out)
        periods += used
        if converged:
            if have_jac:
                # Polish with one chord step (the last Jacobian): nearly
                # free, and it takes a just-converged orbit well below tol.
                delta = np.linalg.solve(jac - np.eye(dim), s - p_s)
                for q in range(dim):
                    s_try[q] = s[q] + delta[q]
                period_map(k, forces, durations, scales, s_try, p_try, acc, no_t, no_out)
                periods += 1
                r_try = _residual(p_try, s_try)
                if r_try < residual:
                    s[:] = s_try
                    p_s[:] = p_try
                    residual = r_try
            else:
                _jacobian(k, forces, durations, scales, s, p_s, jac, work_in, work_out, work_acc, no_t, no_out)
                periods += 3
            multiplier = _spectral_radius(jac)
            if multiplier <= 1.0 + 1e-6:
                method = METHOD_NEWTON
                break
            multiplier = np.nan  # an orbit, but not one the motion settles on
        # A stretch of plain iteration, then Newton again.
        end = min(max_periods, periods + stretch)
        while periods < end:
            period_map(k, forces, durations, scales, plain, p_s, acc, no_t, no_out)
            periods += 1
            if not _residual(p_s, origin) <= DIVERGED:
                diverged = True  # growing without bound (or overflowed): no orbit to find
                break
            residual = _residual(p_s, plain)
            if residual <= tol:
                method = METHOD_ITERATION
                break
            if not first_plain and _residual(p_s, plain_prev) <= tol:
                method = METHOD_PERIOD2
                residual = _residual(p_s, plain_prev)
                _mean_of_two_periods(acc, acc_prev)
                break
            first_plain = False
            plain_prev[:] = plain
            acc_prev[:] = acc
            plain[:] = p_s
        if method != METHOD_NONE:
            s[:] = plain
            break
        if diverged:
            break
        stretch *= 2
    if method == METHOD_ITERATION:
        _jacobian(k, forces, durations, scales, s, p_s, jac, work_in, work_out, work_acc, no_t, no_out)
        periods += 3
        multiplier = _spectral_radius(jac)
    if method == METHOD_NEWTON or method == METHOD_ITERATION:
        # Step once along the map (no worse on a stable orbit, and exact
        # x_dot = 0 when the period ends stuck), then verify with one more
        # period from the returned orbit.
        s[:] = p_s
        period_map(k, forces, durations, scales, s, p_s, acc, no_t, no_out)
        periods += 1
        residual = _residual(p_s, s)
        if not residual <= tol:
            method = METHOD_NONE
    elif method == METHOD_NONE:
        s[:] = plain
        if not first_plain:
            acc[:] = acc_prev  # the last period of the plain iteration
    orbit[:] = s
    acc_out[:] = acc
    velocity = np.nan if diverged else acc[ACC_DISTANCE] / period
    return velocity, residual, method, periods, multiplier


@njit(cache=True)
def reference_force(k, amplitude):
    """Force (N) that scales the steady-state tolerance: the amplitude, or with the integrator
    engine the force of the drive amplitude at xi = 0; N when that is zero."""
    ref = abs(force_law(k, amplitude)) if k[K_ENGINE] == ENGINE_INTEGRATOR else abs(amplitude)
    return ref if ref > 0.0 else k[_N]


@njit(cache=True)
def map_scales(k, amplitude):
    """Scales of the Poincare map's state (x_dot, xi, xi_dot[, current]) for the drive amplitude."""
    ref = reference_force(k, amplitude)
    scales = np.ones(map_dimension(k))
    scales[0] = ref * k[_OMEGA] / k[_C]
    scales[1] = ref / k[_C]
    scales[2] = ref * k[_OMEGA] / k[_C]
    return scales


@njit(cache=True)
def rest_state(k, forces, durations, scales, s0):
    """s0 becomes the scaled state at rest at a period boundary (the coil current, with back-EMF,
    on the periodic orbit of the coil with its inductance at xi = 0)."""
    s0[:] = 0.0
    if s0.shape[0] > 3:
        s0[3] = periodic_current(k, forces, durations) / scales[3]


@njit(cache=True)
def long_run_average(k, forces, durations, period, scales, s0, n_blocks, block_periods, tol, excursion_limit,
                     acc_out):
    """The average velocity over n_blocks blocks of block_periods whole periods from the scaled state s0.

    What x_t / t measures after a transient: V = (x(t_end) - x(t_start)) / (t_end - t_start).
    Returns (V m/s, sample standard deviation of the blocks' averages m/s, reason, periods
    simulated, settled); acc_out gets the per-period means of the accumulators over all the
    periods (the extremes of xi over all of them). reason: REASON_DIVERGED where the state grew
    beyond DIVERGED, or that of feasibility where a period leaves the model's validity (the
    average is then not computed), else REASON_NONE. Settled: a period changed the state by at
    most tol (> 0): the motion has reached a T-periodic orbit after all, and s0 is set to it
    (the average is then not computed).
    """
    no_t = np.empty(0)
    no_out = np.empty((N_OUT, 0))
    dim = s0.shape[0]
    s = s0.copy()
    p_s = np.empty(dim)
    origin = np.zeros(dim)
    acc = np.empty(N_ACC)
    total = np.zeros(N_ACC)
    total[ACC_XI_MIN] = np.inf
    total[ACC_XI_MAX] = -np.inf
    block = np.empty(n_blocks)
    count = 0
    for b in range(n_blocks):
        distance = 0.0
        for _ in range(block_periods):
            period_map(k, forces, durations, scales, s, p_s, acc, no_t, no_out)
            count += 1
            if not _residual(p_s, origin) <= DIVERGED:
                acc_out[:] = acc
                return np.nan, np.nan, REASON_DIVERGED, count, False
            reason, _ = feasibility(k, acc, excursion_limit)
            if reason != REASON_NONE:
                acc_out[:] = acc
                return np.nan, np.nan, reason, count, False
            if _residual(p_s, s) <= tol:
                s0[:] = p_s
                return np.nan, np.nan, REASON_NONE, count, True
            distance += acc[ACC_DISTANCE]
            for i in range(N_ACC):
                if i == ACC_XI_MIN:
                    total[i] = min(total[i], acc[i])
                elif i == ACC_XI_MAX or i == ACC_MAX_XI:
                    total[i] = max(total[i], acc[i])
                else:
                    total[i] += acc[i]
            s[:] = p_s
        block[b] = distance / (block_periods * period)
    for i in range(N_ACC):
        if i == ACC_XI_MIN or i == ACC_XI_MAX or i == ACC_MAX_XI:
            acc_out[i] = total[i]
        else:
            acc_out[i] = total[i] / count
    spread = np.std(block) * math.sqrt(n_blocks / (n_blocks - 1.0)) if n_blocks > 1 else 0.0
    return np.mean(block), spread, REASON_NONE, count, False


@njit(cache=True)
def feasibility(k, acc, excursion_limit):
    """(reason, how far beyond) for an orbit's extremes of xi: REASON_FORCE_REVERSAL where the linear
    force law's 1 + force_gradient xi reaches 0 (by -min(1 + force_gradient xi) >= 0), REASON_EXCURSION
    where the core passes excursion_limit (m; 0: no limit) on a side without a stop (by
    |xi| / limit - 1); (REASON_NONE, 0) inside the model's validity."""
    xi_low = acc[ACC_XI_MIN]
    xi_high = acc[ACC_XI_MAX]
    gradient = k[K_GRADIENT]
    if gradient != 0.0:
        weakest = min(1.0 + gradient * xi_low, 1.0 + gradient * xi_high)
        if weakest <= 0.0:
            return REASON_FORCE_REVERSAL, -weakest
    if excursion_limit > 0.0:
        excess = 0.0
        if not k[K_STOP_FORWARD] > 0.0:
            excess = max(excess, xi_high / excursion_limit - 1.0)
        if not k[K_STOP_BACKWARD] > 0.0:
            excess = max(excess, -xi_low / excursion_limit - 1.0)
        if excess > 0.0:
            return REASON_EXCURSION, excess
    return REASON_NONE, 0.0


@njit(cache=True)
def evaluate_orbit(k, forces, durations, period, scales, s0, n_pre, tol, max_periods, n_blocks, block_periods,
                   excursion_limit, orbit, acc_out):
    """steady_orbit, then what the model predicts where it does not converge, and whether it is valid.

    Where no T-periodic orbit converged and n_blocks > 0, the motion is continued from where the
    search left it (the transient) for n_blocks * block_periods whole periods and its long-run
    average taken (long_run_average), except on a cycle of two periods (method period-2), whose
    mean over the two is that average exactly (spread 0); if it settles on a T-periodic orbit on the way (a search
    that Newton's method spent on a non-smooth map), that orbit is polished and verified as a
    converged steady state instead. Returns (velocity m/s, residual, method, periods simulated,
    multiplier, status, reason, spread m/s, infeasibility): status STATUS_CONVERGED (the orbit),
    STATUS_AVERAGED (the long-run average, spread the standard deviation of its blocks),
    STATUS_INFEASIBLE (diverged, or outside the model's validity, see feasibility; the
    velocity is then no prediction) or STATUS_UNSOLVED (not converged, no averaging asked).
    """
    velocity, residual, method, count, multiplier = steady_orbit(k, forces, durations, period, scales, s0, n_pre,
                                                                 tol, max_periods, orbit, acc_out)
    converged = method == METHOD_NEWTON or method == METHOD_ITERATION
    status = STATUS_CONVERGED if converged else STATUS_UNSOLVED
    reason = REASON_NONE
    spread = 0.0
    infeasibility = 0.0
    if not math.isfinite(velocity):
        status = STATUS_INFEASIBLE
        reason = REASON_DIVERGED
        infeasibility = np.inf
    elif method == METHOD_PERIOD2 and n_blocks > 0:
        # A cycle of two periods: its mean over the two (velocity) is the long-run average exactly.
        status = STATUS_AVERAGED
    elif not converged and n_blocks > 0:
        average, spread, why, used, settled = long_run_average(k, forces, durations, period, scales, orbit,
                                                               n_blocks, block_periods, tol, excursion_limit, acc_out)
        count += used
        if settled:
            start = orbit.copy()
            velocity, residual, method, used, multiplier = steady_orbit(k, forces, durations, period, scales,
                                                                        start, 0, tol, max_periods, orbit, acc_out)
            count += used
            converged = method == METHOD_NEWTON or method == METHOD_ITERATION
            if not converged:
                average, spread, why, used, _ = long_run_average(k, forces, durations, period, scales, orbit,
                                                                 n_blocks, block_periods, 0.0, excursion_limit,
                                                                 acc_out)
                count += used
        if converged:
            status = STATUS_CONVERGED
            spread = 0.0
        elif why == REASON_DIVERGED:
            status = STATUS_INFEASIBLE
            reason = REASON_DIVERGED
            infeasibility = np.inf
            velocity = np.nan
        elif why != REASON_NONE:  # left the model's validity on the way: no average of a valid motion
            status = STATUS_INFEASIBLE
            velocity = np.nan
        else:
            status = STATUS_AVERAGED
            velocity = average
    if reason == REASON_NONE:
        reason, infeasibility = feasibility(k, acc_out, excursion_limit)
        if reason != REASON_NONE:
            status = STATUS_INFEASIBLE
    return velocity, residual, method, count, multiplier, status, reason, spread, infeasibility


@njit(cache=True)
def steady_grid(k, periods, duties, amplitude, warm_from, n_pre_cold, tol, max_periods, retry_cold,
                n_blocks, block_periods, excursion_limit,
                velocity, residual, method, n_periods, multiplier, acc, orbit, status, reason, spread,
                infeasibility):
    """Evaluations (evaluate_orbit) of PWM points (periods s, duties) in the given order.

    amplitude: the force while on (N), or with the integrator engine the drive u.
    warm_from[i] is the index of an earlier point whose orbit starts point i,
    or -1 to start from rest with n_pre_cold plain periods first; a warm
    start that fails is retried from rest when retry_cold is true; then, with
    n_blocks > 0, the long-run average where nothing converged.
    orbit: n x map_dimension(k), scaled.
    """
    forces = np.empty(2)
    durations = np.empty(2)
    forces[0] = amplitude
    forces[1] = 0.0
    scales = map_scales(k, amplitude)
    dim = scales.shape[0]
    s0 = np.empty(dim)
    s_out = np.empty(dim)
    acc_i = np.empty(N_ACC)
    for i in range(periods.shape[0]):
        durations[0] = duties[i] * periods[i]
        durations[1] = periods[i] - durations[0]
        src = warm_from[i]
        if src >= 0 and (method[src] == METHOD_NEWTON or method[src] == METHOD_ITERATION):
            s0[:] = orbit[src]
            n_pre = 0
        else:
            rest_state(k, forces, durations, scales, s0)
            n_pre = n_pre_cold
        retry = src >= 0 and retry_cold
        vel, res, meth, count, mult, stat, why, sd, beyond = evaluate_orbit(
            k, forces, durations, periods[i], scales, s0, n_pre, tol, max_periods, 0 if retry else n_blocks,
            block_periods, excursion_limit, s_out, acc_i)
        if retry and meth != METHOD_NEWTON and meth != METHOD_ITERATION:
            # The warm start failed: retry from rest.
            rest_state(k, forces, durations, scales, s0)
            vel, res, meth, count2, mult, stat, why, sd, beyond = evaluate_orbit(
                k, forces, durations, periods[i], scales, s0, n_pre_cold, tol, max_periods, n_blocks,
                block_periods, excursion_limit, s_out, acc_i)
            count += count2
        velocity[i] = vel
        residual[i] = res
        method[i] = meth
        n_periods[i] = count
        multiplier[i] = mult
        acc[i] = acc_i
        orbit[i] = s_out
        status[i] = stat
        reason[i] = why
        spread[i] = sd
        infeasibility[i] = beyond
