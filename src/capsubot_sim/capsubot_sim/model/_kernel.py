"""The compiled physics kernel: the single implementation of eqs. (1)-(5).

Everything in capsubot_sim.model (propagation, sampling, the Poincare map,
steady states, grids) runs through these numba functions; the public modules
are thin wrappers that validate input and build result objects.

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
c/(M omega), N/c.
"""
from __future__ import annotations

import math

import numpy as np

from capsubot_sim.cache import configure_numba_cache

configure_numba_cache()  # before the first @njit(cache=True): a writable cache on every install

from numba import njit  # noqa: E402

_M, _m, _C, _N, _OMEGA, _OMEGA_STICK, _A_SLIDE, _XI_SLIDE, _V_GAIN, _U_STICK = range(10)

# |c xi - Fe| within this relative band of N counts as "at the threshold";
# the sign of xi_dot then decides between stick and slip (eq. 5 at equality).
THRESHOLD_RTOL = 1e-12
# Consecutive zero-length segments allowed before the kernel gives up: a
# consistent mode choice never needs more than two in a row.
MAX_ZERO_SEGMENTS = 16
_TWO_PI = 2.0 * math.pi
_EPS = 2.220446049250313e-16

# Accumulators filled by run_pieces (added to, in these slots).
ACC_DISTANCE, ACC_FRICTION_WORK, ACC_SOLENOID_WORK, ACC_STUCK_TIME, ACC_ON_TIME = range(5)
N_ACC = 5
# Rows of the sample output array.
OUT_X, OUT_X_DOT, OUT_XI, OUT_XI_DOT, OUT_FORCE, OUT_FRICTION, OUT_STUCK = range(7)
N_OUT = 7
# Relative finite-difference step of the map Jacobian (scaled units).
FD_STEP = 1e-7
# Newton iterations per attempt, and uphill steps in a row it may take.
MAX_NEWTON = 40
MAX_UPHILL = 3
# Periods of plain iteration after the first failed Newton attempt (doubling after each).
ITERATION_STRETCH = 50
# Steady-state methods.
METHOD_NONE, METHOD_NEWTON, METHOD_ITERATION, METHOD_PERIOD2 = 0, 1, 2, 3


@njit(cache=True)
def make_constants(M, m, c, N):
    """The constants array of the kernel from the masses (kg), spring (N/m) and friction N (N)."""
    k = np.empty(10)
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
def run_pieces(k, x, v, xi, w, forces, durations, sample_t, out, acc):
    """Exact motion through consecutive constant-force pieces.

    forces (N) and durations (s) describe the pieces; sample_t are sorted
    offsets (s) from the start at which the state is written into the columns
    of out (N_OUT x len(sample_t)); offsets at or past the end get the final
    state. acc (N_ACC) is added to: distance (m), friction work N*int|x_dot| dt
    (J), solenoid work int Fe xi_dot dt (J), stuck time (s), on-time with
    Fe != 0 (s). Returns (x, x_dot, xi, xi_dot, mode, number of events).
    """
    n_samples = sample_t.shape[0]
    c = k[_C]
    n = k[_N]
    j = 0
    t_start = 0.0
    x_begin = x
    mode = select_mode(k, v, xi, w, forces[0] if forces.shape[0] > 0 else 0.0)
    n_events = 0
    zero_run = 0
    fe = 0.0
    for p in range(forces.shape[0]):
        fe = forces[p]
        remaining = durations[p]
        if remaining <= 0.0:
            continue
        if fe != 0.0:
            acc[ACC_ON_TIME] += remaining
        mode = select_mode(k, v, xi, w, fe)
        while True:
            if mode == 0:
                t_event = stick_exit_time(k, fe, xi, w)
                ends_piece = t_event >= remaining
                dt = remaining if ends_piece else t_event
                t_end = t_start + dt
                while j < n_samples and sample_t[j] < t_end:
                    tau = max(0.0, sample_t[j] - t_start)
                    xi_j, w_j = stick_state(k, fe, xi, w, tau)
                    _write_sample(out, j, x, 0.0, xi_j, w_j, fe, -(c * xi_j - fe), True)
                    j += 1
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
                v = 0.0
                t_start = t_end
                remaining -= dt
                mode = select_mode(k, 0.0, xi, w, fe)
            n_events += 1
            if dt == 0.0:
                zero_run += 1
                if zero_run > MAX_ZERO_SEGMENTS:
                    raise RuntimeError('capsule model: no progress at a mode switch (inconsistent event logic)')
            else:
                zero_run = 0
    while j < n_samples:
        stuck = mode == 0
        friction = -(c * xi - fe) if stuck else -n * mode
        _write_sample(out, j, x, v, xi, w, fe, friction, stuck)
        j += 1
    acc[ACC_DISTANCE] += x - x_begin
    return x, v, xi, w, mode, n_events


@njit(cache=True)
def period_map(k, forces, durations, scales, s_in, s_out, acc, no_t, no_out):
    """Poincare map over one period on scaled (x_dot, xi, xi_dot); acc is reset and filled."""
    for i in range(N_ACC):
        acc[i] = 0.0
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
    for i in range(3):
        for q in range(3):
            work_in[q] = s[q]
        step = FD_STEP * max(1.0, abs(s[i]))
        work_in[i] += step
        period_map(k, forces, durations, scales, work_in, work_out, work_acc, no_t, no_out)
        for q in range(3):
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
        system = jac - np.eye(3)
        if not np.all(np.isfinite(system)) or abs(np.linalg.det(system)) < 1e-300:
            break
        delta = np.linalg.solve(system, s - p_s)
        # Backtrack until the residual falls. The map is only piecewise
        # smooth, so if it never does, take the shortest step anyway, but
        # only a few times in a row (a run of such steps can wander off).
        lam = 1.0
        for _ in range(8):
            for q in range(3):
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

    s0 and orbit are scaled (x_dot, xi, xi_dot); residual is the max-norm of
    P(orbit) - orbit in those units. acc_out gets the accumulators over one
    period of the returned orbit (per-period means for a period-2 cycle).
    Returns (velocity m/s, residual, method, periods simulated, spectral
    radius of the map Jacobian at the orbit).
    """
    no_t = np.empty(0)
    no_out = np.empty((N_OUT, 0))
    s = s0.copy()
    p_s = np.empty(3)
    s_try = np.empty(3)
    p_try = np.empty(3)
    acc = np.empty(N_ACC)
    acc_prev = np.empty(N_ACC)
    work_in = np.empty(3)
    work_out = np.empty(3)
    work_acc = np.empty(N_ACC)
    jac = np.empty((3, 3))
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
                delta = np.linalg.solve(jac - np.eye(3), s - p_s)
                for q in range(3):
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
            residual = _residual(p_s, plain)
            if residual <= tol:
                method = METHOD_ITERATION
                break
            if not first_plain and _residual(p_s, plain_prev) <= tol:
                method = METHOD_PERIOD2
                residual = _residual(p_s, plain_prev)
                for i in range(N_ACC):
                    acc[i] = 0.5 * (acc[i] + acc_prev[i])
                break
            first_plain = False
            plain_prev[:] = plain
            acc_prev[:] = acc
            plain[:] = p_s
        if method != METHOD_NONE:
            s[:] = plain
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
    return acc[ACC_DISTANCE] / period, residual, method, periods, multiplier


@njit(cache=True)
def steady_grid(k, periods, duties, amplitude, warm_from, n_pre_cold, tol, max_periods,
                velocity, residual, method, n_periods, multiplier, acc, orbit):
    """Steady states of PWM points (periods s, duties) in the given order.

    warm_from[i] is the index of an earlier point whose orbit starts point i,
    or -1 to start from rest with n_pre_cold plain periods first.
    """
    forces = np.empty(2)
    durations = np.empty(2)
    forces[0] = amplitude
    forces[1] = 0.0
    ref = amplitude if amplitude > 0.0 else k[_N]
    scales = np.empty(3)
    scales[0] = ref * k[_OMEGA] / k[_C]
    scales[1] = ref / k[_C]
    scales[2] = ref * k[_OMEGA] / k[_C]
    s0 = np.empty(3)
    s_out = np.empty(3)
    acc_i = np.empty(N_ACC)
    for i in range(periods.shape[0]):
        durations[0] = duties[i] * periods[i]
        durations[1] = periods[i] - durations[0]
        src = warm_from[i]
        if src >= 0 and (method[src] == METHOD_NEWTON or method[src] == METHOD_ITERATION):
            s0[:] = orbit[src]
            n_pre = 0
        else:
            s0[:] = 0.0
            n_pre = n_pre_cold
        vel, res, meth, count, mult = steady_orbit(k, forces, durations, periods[i], scales, s0, n_pre,
                                                   tol, max_periods, s_out, acc_i)
        if meth != METHOD_NEWTON and meth != METHOD_ITERATION and src >= 0:
            # The warm start failed: retry from rest.
            s0[:] = 0.0
            vel, res, meth, count2, mult = steady_orbit(k, forces, durations, periods[i], scales, s0,
                                                        n_pre_cold, tol, max_periods, s_out, acc_i)
            count += count2
        velocity[i] = vel
        residual[i] = res
        method[i] = meth
        n_periods[i] = count
        multiplier[i] = mult
        acc[i] = acc_i
        orbit[i] = s_out
