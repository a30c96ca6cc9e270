"""Sweeps and eq. (15): V(tau) or V(T) curves of a recording, fitted and checked (paper sect. 7).

A sweep (several duties at one period, or several periods at one duty) gives the curve
V(tau) or V(T) (the paper's Figs. 7, 9, 10), with the model's steady-state curve over it
when capsubot_sim is installed, the fit of eq. (15) V = A sin(pi (tau - tau_c) / omega_s)
by Levenberg-Marquardt with standard errors and 95 % confidence intervals (Table 3), and
the central-symmetry check of sect. 7.1.1 (tau_c against 0.5, and V(tau) + V(1 - tau) on
the data). Every number is SI unless named *_dimensionless (the paper's V c / (F omega)
and omega T).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import optimize, stats

from .loading import Command
from .stretches import Stretch, VelocityEstimate

CONFIDENCE = 0.95
MIN_SWEEP_POINTS = 3
MIN_FIT_POINTS = 4


@dataclasses.dataclass
class Sweep:
    """Velocities over duty at a fixed period (kind 'duty') or over period at a fixed duty ('period')."""

    kind: str
    fixed: float
    amplitude: float
    x: np.ndarray
    velocity: np.ndarray
    uncertainty: np.ndarray

    @property
    def label(self) -> str:
        return (f'duty sweep at T = {self.fixed:.6g} s' if self.kind == 'duty'
                else f'period sweep at tau = {self.fixed:.6g}')


def find_sweeps(stretches: Sequence[Stretch]) -> list[Sweep]:
    """Groups of measured driving stretches with >= 3 distinct duties (or periods) at one
    period (or duty) and amplitude."""
    measured = [(s.command, s.estimate) for s in stretches
                if s.command is not None and s.command.driving and s.estimate is not None]
    sweeps = []
    for kind, fixed_of, x_of in (('duty', lambda c: c.period, lambda c: c.duty),
                                 ('period', lambda c: c.duty, lambda c: c.period)):
        groups: dict[tuple[float, float], list[tuple[Command, VelocityEstimate]]] = {}
        for command, estimate in measured:
            key = (round(fixed_of(command), 9), round(command.amplitude, 9))
            groups.setdefault(key, []).append((command, estimate))
        for (fixed, amplitude), members in groups.items():
            if len({round(x_of(c), 9) for c, _ in members}) < MIN_SWEEP_POINTS:
                continue
            members = sorted(members, key=lambda member: x_of(member[0]))
            sweeps.append(Sweep(
                kind, fixed, amplitude,
                np.array([x_of(c) for c, _ in members]),
                np.array([e.velocity for _, e in members]),
                np.array([e.velocity_uncertainty for _, e in members])))
    return sweeps


def eq15(tau, amplitude, tau_c, omega_s):
    """Eq. (15): V = A sin(pi (tau - tau_c) / omega_s)."""
    return amplitude * np.sin(np.pi * (np.asarray(tau, dtype=float) - tau_c) / omega_s)


@dataclasses.dataclass
class Eq15Fit:
    """Least-squares fit of eq. (15); A in the velocity's unit, tau_c and omega_s dimensionless.

    stderr: standard errors from the covariance scaled by the residual variance;
    ci95: value -/+ t(0.975, n - 3) * stderr.
    """

    amplitude: float
    tau_c: float
    omega_s: float
    stderr: dict
    ci95: dict
    n: int
    dof: int
    residual_std: float
    covariance: list

    def values(self) -> dict:
        return {'A': self.amplitude, 'tau_c': self.tau_c, 'omega_s': self.omega_s}

    def contains(self, name: str, value: float) -> bool:
        low, high = self.ci95[name]
        return low <= value <= high

    @classmethod
    def from_dict(cls, data: dict) -> Eq15Fit:
        values = data['values']
        return cls(values['A'], values['tau_c'], values['omega_s'], dict(data['stderr']),
                   {k: tuple(v) for k, v in data['ci95'].items()}, data['n'], data['dof'],
                   data['residual_std'], data['covariance'])

    def as_dict(self) -> dict:
        return {'values': self.values(), 'stderr': self.stderr,
                'ci95': {k: list(v) for k, v in self.ci95.items()}, 'n': self.n, 'dof': self.dof,
                'residual_std': self.residual_std, 'covariance': self.covariance,
                'confidence': CONFIDENCE}


def _initial_guess(tau: np.ndarray, velocity: np.ndarray) -> tuple[float, float, float]:
    """Best (A, tau_c, omega_s) on a grid (A solved linearly), tau_c near the middle of [0, 1]
    so that the central zero is the one found."""
    best = (math.inf, 0.0, 0.5, 0.35)
    for tau_c in np.linspace(0.25, 0.75, 51):
        for omega_s in np.linspace(0.08, 1.2, 113):
            basis = np.sin(np.pi * (tau - tau_c) / omega_s)
            norm = float(basis @ basis)
            if norm <= 1e-12:
                continue
            amplitude = float(basis @ velocity) / norm
            residual = velocity - amplitude * basis
            sse = float(residual @ residual)
            if sse < best[0]:
                best = (sse, amplitude, tau_c, omega_s)
    return best[1], best[2], best[3]


def fit_eq15(tau: npt.ArrayLike, velocity: npt.ArrayLike) -> Eq15Fit:
    """Fit eq. (15) to (tau, V) by Levenberg-Marquardt (scipy curve_fit, method 'lm')."""
    tau_given = np.asarray(tau, dtype=float)
    velocity_given = np.asarray(velocity, dtype=float)
    keep = np.isfinite(tau_given) & np.isfinite(velocity_given)
    tau_fit, velocity_fit = tau_given[keep], velocity_given[keep]
    n = len(tau_fit)
    if n < MIN_FIT_POINTS:
        raise ValueError(f'eq. (15) has 3 parameters: {n} points given, at least {MIN_FIT_POINTS} needed')
    p0 = _initial_guess(tau_fit, velocity_fit)
    popt, pcov = optimize.curve_fit(eq15, tau_fit, velocity_fit, p0=p0, method='lm', maxfev=20000)
    if popt[2] < 0.0:
        # (A, tau_c, -w) is the same curve as (-A, tau_c, w): report w > 0.
        flip = np.diag([-1.0, 1.0, -1.0])
        popt, pcov = flip @ popt, flip @ pcov @ flip
    dof = n - 3
    residual = velocity_fit - eq15(tau_fit, *popt)
    residual_std = math.sqrt(float(residual @ residual) / dof)
    stderr = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
    t_value = float(stats.t.ppf(0.5 + CONFIDENCE / 2.0, dof))
    names = ('A', 'tau_c', 'omega_s')
    return Eq15Fit(
        amplitude=float(popt[0]), tau_c=float(popt[1]), omega_s=float(popt[2]),
        stderr={k: float(e) for k, e in zip(names, stderr, strict=True)},
        ci95={k: (float(v - t_value * e), float(v + t_value * e)) for k, v, e in zip(names, popt, stderr, strict=True)},
        n=n, dof=dof, residual_std=residual_std, covariance=np.asarray(pcov).tolist())


def central_symmetry(fit: Eq15Fit, tau: npt.ArrayLike | None = None,
                     velocity: npt.ArrayLike | None = None) -> dict:
    """Sect. 7.1.1: is the curve centrally symmetric about (0.5, 0)?

    From the fit: tau_c - 0.5, in standard errors, and whether the 95 % interval
    holds 0.5. From the data (if given): V(tau) + V(1 - tau) for the duties
    measured on both sides, which is 0 for a symmetric curve.
    """
    result = {
        'tau_c': fit.tau_c,
        'tau_c_ci95': list(fit.ci95['tau_c']),
        'deviation_from_half': fit.tau_c - 0.5,
        'deviation_in_stderr': (fit.tau_c - 0.5) / fit.stderr['tau_c'] if fit.stderr['tau_c'] > 0 else math.nan,
        'half_within_ci95': fit.contains('tau_c', 0.5),
    }
    if tau is not None and velocity is not None:
        tau = np.asarray(tau, dtype=float)
        velocity = np.asarray(velocity, dtype=float)
        pairs = []
        for i, t in enumerate(tau):
            if t >= 0.5 - 1e-9:
                continue
            mirror = np.flatnonzero(np.isclose(tau, 1.0 - t, atol=1e-6))
            if mirror.size:
                pairs.append({'tau': float(t), 'velocity': float(velocity[i]),
                              'velocity_mirror': float(np.mean(velocity[mirror])),
                              'sum': float(velocity[i] + np.mean(velocity[mirror]))})
        result['pairs'] = pairs
        scale = float(np.max(np.abs(velocity))) if velocity.size else math.nan
        result['pair_sum_rms_relative'] = (
            math.sqrt(float(np.mean([p['sum'] ** 2 for p in pairs]))) / scale if pairs and scale > 0 else math.nan)
    return result


def sign_changes(x: npt.ArrayLike, velocity: npt.ArrayLike) -> list[float]:
    """Where V changes sign along x (linear interpolation between neighbours), e.g. the
    resonance period of sect. 7.2."""
    x = np.asarray(x, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    found = []
    for i in range(len(x) - 1):
        v0, v1 = velocity[i], velocity[i + 1]
        if v0 == 0.0:
            found.append(float(x[i]))
        elif v0 * v1 < 0.0:
            found.append(float(x[i] - v0 * (x[i + 1] - x[i]) / (v1 - v0)))
    return found


def model_curve(sweep: Sweep, points: int = 41, params=None) -> dict | None:
    """The model's steady-state V along a sweep at the sweep's on-voltage, or None without capsubot_sim.

    params: capsubot_sim.model.ModelParams (Table 1 and the ideal solenoid by
    default; a model file's, e.g. an identified one, with --model).
    """
    try:
        from capsubot_sim.model import ModelParams, steady_state_grid
    except ImportError:
        return None
    params = params or ModelParams()
    force = abs(params.force_at_voltage(sweep.amplitude))
    if sweep.kind == 'duty':
        x = np.linspace(max(0.02, sweep.x.min() - 0.02), min(0.98, sweep.x.max() + 0.02), points)
        periods, duties = np.full_like(x, sweep.fixed), x
    else:
        x = np.linspace(sweep.x.min(), sweep.x.max(), points)
        periods, duties = x, np.full_like(x, sweep.fixed)
    grid = steady_state_grid(params, periods, duties, amplitude=sweep.amplitude)
    velocity = np.where(grid.converged, grid.velocity, np.nan)
    return {'x': x.tolist(), 'velocity': np.asarray(velocity, dtype=float).tolist(), 'force_N': force,
            'params': params.as_dict(), 'nominal_voltage_V': params.nominal_voltage,
            'velocity_scale_m_s': force * params.omega / params.c, 'omega_rad_s': params.omega}
