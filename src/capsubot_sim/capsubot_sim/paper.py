"""Reproduction of the paper's simulation results (Section 5): Figs. 2 and 3 and the symmetry (9).

All quantities here are the paper's dimensionless ones: omega*T for the
period, V c / (F0 omega) for the average velocity (named *_dimensionless or
omega_T), with the scales of the reproduced model (Table 1). Another model
(e.g. one identified from the prototype) can be overlaid: it is evaluated at
the same periods in seconds and on-voltage (its nominal voltage), and its V
shown in the same scales, beside what the paper measured (Table 2, Table 3's
tau_c, the sign changes of sect. 7.2: capsubot_sim.paper_measurements). Plots
are written with matplotlib's Agg backend.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib

import numpy as np
from scipy.optimize import brentq

from capsubot_sim.model import ModelParams, steady_state, steady_state_grid
from capsubot_sim.paper_measurements import (
    MEASURED_EXTREMES,
    MEASURED_SIGN_CHANGES_2PI,
    compare,
    comparison_lines,
    model_velocity_dimensionless,
)

TWO_PI = 2.0 * math.pi
# Fig. 2: post- and pre-resonance periods, omega*T / (2 pi).
FIG2_PERIODS_2PI = (0.66, 1.10)
# Fig. 3: duty and the sign changes the paper reports, omega*T / (2 pi).
FIG3_DUTY = 0.3
PAPER_SIGN_CHANGES_2PI = (1.0, 1.14)
FIG3_RANGE_2PI = (0.2, 2.5)
# Acceptance of a located sign change against the paper's, in omega*T / (2 pi).
SIGN_CHANGE_TOLERANCE_2PI = 0.01
# Step either side of a sign change at which V is sampled to tell a jump (through resonance) from a zero.
_SIDE_STEP_2PI = 1e-3
@dataclasses.dataclass(frozen=True)
class SignChange:
    """A sign change of V(omega*T) at fixed duty.

    omega_T_2pi: location in units of 2 pi; velocity_left/right_dimensionless:
    V a step of 1e-3 * 2 pi either side; jump: V changes sign by a jump
    (the orbit's amplitude diverges at resonance) rather than through zero.
    """

    omega_T_2pi: float
    velocity_left_dimensionless: float
    velocity_right_dimensionless: float
    jump: bool


class NoSteadyState(ValueError):
    """No steady state converged at omega_T (dimensionless period), e.g. right at a resonance."""

    def __init__(self, omega_T: float, duty: float, method: str):
        super().__init__(f'no steady state at omega*T = {omega_T!r}, duty {duty!r} ({method})')
        self.omega_T = omega_T


def velocity_dimensionless(params: ModelParams, omega_T: float, duty: float) -> float:
    """Steady-state V c / (F0 omega) at dimensionless period omega*T; NoSteadyState if it does not converge."""
    result = steady_state(params, omega_T / params.omega, duty)
    if not result.converged:
        raise NoSteadyState(omega_T, duty, result.method)
    return result.velocity_dimensionless


def grid_velocity_dimensionless(params: ModelParams, omega_T: np.ndarray, duties: np.ndarray) -> np.ndarray:
    """V c / (F0 omega) on the outer grid omega_T x duties (shape len(omega_T), len(duties)); NaN where unconverged."""
    omega_T = np.asarray(omega_T, dtype=float)
    duties = np.asarray(duties, dtype=float)
    periods = np.repeat(omega_T / params.omega, duties.size)
    duty_column = np.tile(duties, omega_T.size)
    result = steady_state_grid(params, periods, duty_column)
    values = np.where(result.converged, result.velocity_dimensionless, np.nan)
    return values.reshape(omega_T.size, duties.size)


def locate_sign_change(params: ModelParams, omega_T_low: float, omega_T_high: float, duty: float) -> SignChange:
    """The sign change of V(omega*T) in a bracket where V has opposite signs at the ends, by brentq.

    At a resonance V changes sign through a divergence of the orbit's size;
    brentq then closes in on a period with no steady state at all, and that
    period is the location (a jump).
    """
    try:
        root = brentq(lambda w: velocity_dimensionless(params, w, duty), omega_T_low, omega_T_high, xtol=1e-4,
                      rtol=1e-12)
    except NoSteadyState as singular:
        root = singular.omega_T
    step = _SIDE_STEP_2PI * TWO_PI
    near = [velocity_dimensionless(params, root + sign * step / 10.0, duty) for sign in (-1.0, 1.0)]
    far = [velocity_dimensionless(params, root + sign * step, duty) for sign in (-1.0, 1.0)]
    # Through a zero, |V| shrinks tenfold with the distance; across a jump it hardly changes.
    jump = all(abs(n) > 0.5 * abs(f) for n, f in zip(near, far, strict=False))
    return SignChange(root / TWO_PI, far[0], far[1], bool(jump))


def locate_sign_changes(params: ModelParams, omega_T: np.ndarray, velocity: np.ndarray,
                        duty: float) -> list[SignChange]:
    """Sign changes of V(omega*T) between neighbouring converged grid points (locate_sign_change).

    Grid points without a steady state (NaN, e.g. exactly at resonance) are
    skipped, so a sign change across one is still bracketed.
    """
    finite = np.flatnonzero(np.isfinite(velocity) & (velocity != 0.0))
    return [locate_sign_change(params, omega_T[i], omega_T[j], duty)
            for i, j in zip(finite[:-1], finite[1:], strict=False) if np.sign(velocity[i]) != np.sign(velocity[j])]


def symmetry_residual(params: ModelParams, omega_T: np.ndarray, duties: np.ndarray) -> float:
    """max |V(tau) + V(1 - tau)| / max |V| over the grid (proposition (9)); duties in (0, 1/2]."""
    forward = grid_velocity_dimensionless(params, omega_T, duties)
    mirrored = grid_velocity_dimensionless(params, omega_T, 1.0 - np.asarray(duties, dtype=float))
    scale = np.nanmax(np.abs(np.concatenate([forward, mirrored])))
    return float(np.nanmax(np.abs(forward + mirrored)) / scale)


def _write_csv(path: pathlib.Path, header: list[str], columns: list[np.ndarray]) -> None:
    with path.open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in zip(*columns, strict=False):
            writer.writerow([f'{value:.12g}' for value in row])


def reproduce(out_dir: str | pathlib.Path, params: ModelParams | None = None,
              model: ModelParams | None = None, model_label: str = 'identified model') -> dict:
    """Write fig2.png/.csv, fig3.png/.csv, summary.md and summary.json into out_dir; return the summary.

    params: the reproduced model (Table 1 by default); model: a second model
    to overlay on Figs. 2 and 3 beside the paper's measurements (labelled
    model_label). The summary: {'reproduction': the sign changes, extrema and
    symmetry of params; 'prototype': model (params where none) beside the
    prototype's measurements, paper_measurements.compare}.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    params = ModelParams() if params is None else params
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    duties = np.round(np.arange(0.005, 1.0, 0.005), 12)
    fig2_omega_T = np.array(FIG2_PERIODS_2PI) * TWO_PI
    fig2 = grid_velocity_dimensionless(params, fig2_omega_T, duties)
    columns = [f'V_dimensionless_omegaT_{k:.2f}x2pi' for k in FIG2_PERIODS_2PI]
    fig2_model = None if model is None else model_velocity_dimensionless(params, model, fig2_omega_T, duties)
    if fig2_model is not None:
        columns += [f'V_model_dimensionless_omegaT_{k:.2f}x2pi' for k in FIG2_PERIODS_2PI]
    _write_csv(out / 'fig2.csv', ['duty'] + columns,
               [duties] + [fig2[i] for i in range(len(FIG2_PERIODS_2PI))]
               + ([] if fig2_model is None else [fig2_model[i] for i in range(len(FIG2_PERIODS_2PI))]))
    figure, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=False)
    for axis, index in zip(axes, (0, 1), strict=False):
        axis.plot(duties, fig2[index], lw=1.5, label='model, Table 1 (ideal)' if model else None)
        if fig2_model is not None:
            axis.plot(duties, fig2_model[index], lw=1.5, ls='--', color='tab:orange', label=model_label)
            measured = MEASURED_EXTREMES[FIG2_PERIODS_2PI[index]]
            for key, color in (('max', 'tab:green'), ('min', 'tab:red')):
                value, error = measured[key]
                axis.axhspan(value - error, value + error, color=color, alpha=0.25, lw=0)
                axis.axhline(value, color=color, lw=0.8, ls=':',
                             label=f'measured V {key} (Table 2)')
            axis.legend(fontsize=7, loc='best')
        axis.axhline(0.0, color='grey', lw=0.5)
        axis.set_xlabel(r'duty $\tau$')
        axis.set_ylabel(r'$V c / (F_0 \omega)$')
        axis.set_title(rf'$\omega T = {FIG2_PERIODS_2PI[index]:.2f} \cdot 2\pi$')
        axis.grid(True, alpha=0.3)
    figure.suptitle('Fig. 2: average velocity against duty')
    figure.tight_layout()
    figure.savefig(out / 'fig2.png', dpi=120)
    plt.close(figure)

    fig3_omega_T = np.linspace(FIG3_RANGE_2PI[0], FIG3_RANGE_2PI[1], 461) * TWO_PI
    fig3 = grid_velocity_dimensionless(params, fig3_omega_T, np.array([FIG3_DUTY]))[:, 0]
    changes = locate_sign_changes(params, fig3_omega_T, fig3, FIG3_DUTY)
    fig3_columns = ['omega_T_2pi', 'V_dimensionless_duty_0.3']
    fig3_values = [fig3_omega_T / TWO_PI, fig3]
    model_duties = tuple(MEASURED_SIGN_CHANGES_2PI)
    fig3_model = None
    if model is not None:
        fig3_model = model_velocity_dimensionless(params, model, fig3_omega_T, np.array(model_duties))
        fig3_columns += [f'V_model_dimensionless_duty_{duty:g}' for duty in model_duties]
        fig3_values += [fig3_model[:, i] for i in range(len(model_duties))]
    _write_csv(out / 'fig3.csv', fig3_columns, fig3_values)
    figure, axis = plt.subplots(figsize=(7, 4))
    axis.plot(fig3_omega_T / TWO_PI, fig3, lw=1.5, label=r'model, Table 1 (ideal), $\tau = 0.3$' if model else None)
    axis.axhline(0.0, color='grey', lw=0.5)
    for change in changes:
        axis.axvline(change.omega_T_2pi, color='tab:red', lw=0.7, ls='--')
    if fig3_model is not None:
        for i, (duty, color) in enumerate(zip(model_duties, ('tab:orange', 'tab:purple'), strict=False)):
            axis.plot(fig3_omega_T / TWO_PI, fig3_model[:, i], lw=1.5, ls='--', color=color,
                      label=rf'{model_label}, $\tau = {duty:g}$')
            axis.axvline(MEASURED_SIGN_CHANGES_2PI[duty], color=color, lw=1.0, ls=':',
                         label=rf'measured sign change, $\tau = {duty:g}$')
        axis.legend(fontsize=7, loc='best')
    axis.set_xlabel(r'$\omega T / 2\pi$')
    axis.set_ylabel(r'$V c / (F_0 \omega)$')
    axis.set_title(rf'Fig. 3: average velocity against period, $\tau = {FIG3_DUTY}$ (dashed: sign changes)')
    axis.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(out / 'fig3.png', dpi=120)
    plt.close(figure)

    symmetry_omega_T = np.linspace(0.3, 2.4, 43) * TWO_PI
    symmetry_duties = np.round(np.arange(0.02, 0.501, 0.02), 12)
    residual = symmetry_residual(params, symmetry_omega_T, symmetry_duties)
    v_half = float(np.nanmax(np.abs(grid_velocity_dimensionless(params, symmetry_omega_T, np.array([0.5])))))

    matches = []
    for paper_value in PAPER_SIGN_CHANGES_2PI:
        nearest = min(changes, key=lambda change: abs(change.omega_T_2pi - paper_value), default=None)
        found = math.nan if nearest is None else nearest.omega_T_2pi
        matches.append({'paper_2pi': paper_value, 'found_2pi': found,
                        'within_tolerance': bool(abs(found - paper_value) <= SIGN_CHANGE_TOLERANCE_2PI),
                        'jump': None if nearest is None else nearest.jump})
    summary = {
        'model': params.as_dict(),
        'sign_changes_2pi': [dataclasses.asdict(change) for change in changes],
        'paper_matches': matches,
        'symmetry_residual_max': residual,
        'velocity_at_half_duty_max_dimensionless': v_half,
        'fig2_extrema': {f'{k:.2f}x2pi': {'min': float(np.nanmin(fig2[i])), 'max': float(np.nanmax(fig2[i])),
                                          'duty_of_min': float(duties[np.nanargmin(fig2[i])]),
                                          'duty_of_max': float(duties[np.nanargmax(fig2[i])])}
                         for i, k in enumerate(FIG2_PERIODS_2PI)},
    }
    lines = [
        '# Paper reproduction (dimensionless: omega*T, V c / (F0 omega))',
        '',
        f'Parameters (Table 1): {params.as_dict()}; omega = {params.omega:.6g} rad/s, '
        f'2 pi / omega = {params.natural_period * 1e3:.6g} ms, F0 omega / c = {params.velocity_scale:.6g} m/s.',
        '',
        f'## Fig. 3 sign changes of V(omega*T) at tau = {FIG3_DUTY}',
        '',
        '| omega*T / 2pi | V left of it | V right of it | kind |',
        '|---|---|---|---|',
    ]
    for change in changes:
        kind = 'jump (resonance)' if change.jump else 'zero crossing'
        lines.append(f'| {change.omega_T_2pi:.6f} | {change.velocity_left_dimensionless:+.6f} | '
                     f'{change.velocity_right_dimensionless:+.6f} | {kind} |')
    lines += ['', '| paper omega*T / 2pi | found | within 0.01 |', '|---|---|---|']
    for match in matches:
        verdict = 'yes' if match['within_tolerance'] else 'NO'
        lines.append(f"| {match['paper_2pi']:.2f} | {match['found_2pi']:.6f} | {verdict} |")
    lines += [
        '',
        '## Fig. 2 extrema',
        '',
        '| omega*T / 2pi | min V | at tau | max V | at tau |',
        '|---|---|---|---|---|',
    ]
    for key, extrema in summary['fig2_extrema'].items():
        lines.append(f"| {key[:-4]} | {extrema['min']:+.6f} | {extrema['duty_of_min']:.3f} | "
                     f"{extrema['max']:+.6f} | {extrema['duty_of_max']:.3f} |")
    lines += [
        '',
        '## Symmetry V(tau) = -V(1 - tau), proposition (9)',
        '',
        f'Grid: omega*T / 2pi in [0.3, 2.4] ({symmetry_omega_T.size} values) x tau in [0.02, 0.5] step 0.02.',
        '',
        f'- max |V(tau) + V(1 - tau)| / max |V| = {residual:.3e}',
        f'- max |V(1/2)| = {v_half:.3e}',
        '',
    ]
    if model is None:  # the reproduced model itself beside the prototype
        model, model_label, fig2_model = params, 'Table 1 (the paper\'s model)', fig2
        fig3_model = model_velocity_dimensionless(params, model, fig3_omega_T, np.array(model_duties))
    prototype = compare(params, model, duties, fig2_model, fig3_omega_T, fig3_model, model_label)
    lines += comparison_lines(prototype)
    (out / 'summary.md').write_text('\n'.join(lines))
    record = {'reproduction': summary, 'prototype': prototype}
    (out / 'summary.json').write_text(json.dumps(_plain(record), indent=2) + '\n')
    return record


def _plain(value):
    """value with NaN and infinities as None (JSON has neither)."""
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
