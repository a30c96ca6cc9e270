"""What the paper measured on the prototype (sect. 7) and how a model compares with it (no rclpy).

The facts: Table 2's extremes of V(tau) at omega T = 0.66 and 1.10 * 2 pi,
the centres of symmetry tau_c of eq. (15) fitted to the measured V(tau)
(Table 3), and the sign changes of V(omega T) at tau = 0.3 and 0.7 (Fig. 10,
sect. 7.2), all in the paper's dimensionless units with Table 1's scales
(omega T; V c / (F0 omega)). A model is compared at the same periods in
seconds and at its nominal voltage, its V in those same units:

* its extremes of V(tau) over the duty grid and where they are, beside
  Table 2 (relative error);
* its tau_c: the zero of V(tau) nearest tau = 1/2 at each period (the
  centre of the sine of eq. (15) is its middle zero), beside Table 3;
* its sign changes of V(omega T) at tau = 0.3 and 0.7 (brentq on V), the
  nearest to the paper's beside it.

The acceptance of issue 18: Table 2 within TABLE2_RELATIVE_TOLERANCE and both
sign changes within SIGN_CHANGE_TOLERANCE_2PI.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import brentq

from capsubot_sim.model import ModelParams, evaluate_grid

TWO_PI = 2.0 * math.pi
# Table 2: the extremes of V at the Fig. 2 periods (omega T / 2 pi): (value, uncertainty), dimensionless.
MEASURED_EXTREMES = {0.66: {'max': (0.032, 0.0008), 'min': (-0.029, 0.0015)},
                     1.10: {'max': (0.104, 0.0009), 'min': (-0.112, 0.0023)}}
# Fig. 10 / sect. 7.2: where V(omega T) changes sign, omega T / 2 pi, at each duty.
MEASURED_SIGN_CHANGES_2PI = {0.3: 0.82, 0.7: 0.77}
# Table 3: eq. (15), V = A sin(pi (tau - tau_c) / omega_s), fitted to the measured V(tau) at the Fig. 2
# periods: (value, standard error) of tau_c, omega_s and A (dimensionless). The signs of A are those of
# sect. 7.1.2's text, the opposite of the printed table: the text says V >= 0 for 0 <= tau <= 0.5 at
# 1.10 * 2 pi and V <= 0 there at 0.66 * 2 pi (as the model's Fig. 2 has it), which with eq. (15) needs
# A < 0 at 1.10 * 2 pi and A > 0 at 0.66 * 2 pi; the table prints the opposite signs.
MEASURED_EQ15 = {0.66: {'tau_c': (0.53453, 0.00735), 'omega_s': (0.33147, 0.00578), 'A': (0.02844, 0.00113)},
                 1.10: {'tau_c': (0.51141, 0.00334), 'omega_s': (0.37698, 0.00542), 'A': (-0.10421, 0.0025)}}
TABLE2_RELATIVE_TOLERANCE = 0.15
SIGN_CHANGE_TOLERANCE_2PI = 0.03


def model_velocity_dimensionless(reference: ModelParams, model: ModelParams, omega_T: np.ndarray,
                                 duties: np.ndarray) -> np.ndarray:
    """V of `model` on the outer grid omega_T x duties, in the dimensionless units of `reference`.

    The periods are omega_T / reference.omega seconds, the on-voltage the model's nominal voltage;
    V (converged, or the long-run average where no periodic steady state exists) is divided by
    reference's F0 omega / c; NaN where the model has no valid motion (infeasible).
    """
    omega_T = np.asarray(omega_T, dtype=float)
    duties = np.asarray(duties, dtype=float)
    periods = np.repeat(omega_T / reference.omega, duties.size)
    result = evaluate_grid(model, periods, np.tile(duties, omega_T.size), amplitude=model.nominal_voltage)
    values = np.where(result.usable, result.velocity / reference.velocity_scale, np.nan)
    return values.reshape(omega_T.size, duties.size)


def _zeros(grid: np.ndarray, values: np.ndarray, function) -> list[float]:
    """Where the sampled function changes sign between finite neighbours, refined by brentq (linear
    interpolation between the samples where brentq cannot: a point without a velocity inside the
    bracket, or an end whose recomputed sign differs in the last digit)."""
    finite = np.flatnonzero(np.isfinite(values) & (values != 0.0))
    found = []
    for i, j in zip(finite[:-1], finite[1:], strict=False):
        if np.sign(values[i]) != np.sign(values[j]):
            try:
                found.append(float(brentq(function, grid[i], grid[j], xtol=1e-5)))
            except ValueError:
                found.append(float(grid[i] - values[i] * (grid[j] - grid[i]) / (values[j] - values[i])))
    return found


def _finite_or_nan(function):
    def wrapped(x: float) -> float:
        value = function(x)
        if not math.isfinite(value):
            raise ValueError('no velocity')
        return value
    return wrapped


def _magnitude(error: float) -> float:
    """|error|, infinite where the model has no such value (NaN)."""
    return abs(error) if math.isfinite(error) else math.inf


def compare(reference: ModelParams, model: ModelParams, duties: np.ndarray, fig2: np.ndarray,
            fig3_omega_T: np.ndarray, fig3: np.ndarray, label: str) -> dict:
    """The model beside the prototype's measurements (module docstring).

    fig2: the model's V on len(MEASURED_EXTREMES) periods x duties; fig3: its V on fig3_omega_T x
    the duties of MEASURED_SIGN_CHANGES_2PI; both model_velocity_dimensionless in reference's units.
    """
    table2: list[dict[str, Any]] = []
    tau_c: list[dict[str, Any]] = []
    for i, omega_t_2pi in enumerate(MEASURED_EXTREMES):
        row = fig2[i]
        for extreme, pick in (('max', np.nanargmax), ('min', np.nanargmin)):
            paper, uncertainty = MEASURED_EXTREMES[omega_t_2pi][extreme]
            if np.all(np.isnan(row)):
                value, at = math.nan, math.nan
            else:
                index = int(pick(row))
                value, at = float(row[index]), float(duties[index])
            table2.append({'omega_T_2pi': omega_t_2pi, 'extreme': extreme, 'model': value, 'model_duty': at,
                           'paper': paper, 'paper_uncertainty': uncertainty,
                           'relative_error': (value - paper) / abs(paper)})

        def at_duty(duty: float, omega_t_2pi=omega_t_2pi) -> float:
            return float(model_velocity_dimensionless(reference, model, np.array([omega_t_2pi * TWO_PI]),
                                                      np.array([duty]))[0, 0])

        zeros = _zeros(duties, row, _finite_or_nan(at_duty))
        centre = min(zeros, key=lambda z: abs(z - 0.5)) if zeros else math.nan
        paper_centre, paper_error = MEASURED_EQ15[omega_t_2pi]['tau_c']
        tau_c.append({'omega_T_2pi': omega_t_2pi, 'model': centre, 'model_zeros': zeros, 'paper': paper_centre,
                      'paper_standard_error': paper_error, 'error': centre - paper_centre})
    sign_changes: list[dict[str, Any]] = []
    for k, (duty, paper) in enumerate(MEASURED_SIGN_CHANGES_2PI.items()):
        def at_period(omega_T: float, duty=duty) -> float:
            return float(model_velocity_dimensionless(reference, model, np.array([omega_T]), np.array([duty]))[0, 0])

        found = [z / TWO_PI for z in _zeros(fig3_omega_T, fig3[:, k], _finite_or_nan(at_period))]
        nearest = min(found, key=lambda z: abs(z - paper)) if found else math.nan
        sign_changes.append({'duty': duty, 'model_2pi': nearest, 'all_model_2pi': found, 'paper_2pi': paper,
                             'error_2pi': nearest - paper})
    worst_table2 = max(_magnitude(row['relative_error']) for row in table2)
    worst_sign = max(_magnitude(row['error_2pi']) for row in sign_changes)
    return {
        'label': label,
        'model': model.as_dict(),
        'dimensionless_scales_of': 'Table 1 (the reproduced model): omega T, V c / (F0 omega)',
        'table2': table2,
        'tau_c': tau_c,
        'sign_changes': sign_changes,
        'criteria': {
            'table2_relative_tolerance': TABLE2_RELATIVE_TOLERANCE,
            'worst_table2_relative_error': worst_table2,
            'table2_met': bool(worst_table2 <= TABLE2_RELATIVE_TOLERANCE),
            'sign_change_tolerance_2pi': SIGN_CHANGE_TOLERANCE_2PI,
            'worst_sign_change_error_2pi': worst_sign,
            'sign_changes_met': bool(worst_sign <= SIGN_CHANGE_TOLERANCE_2PI),
        },
    }


def comparison_lines(comparison: dict) -> list[str]:
    """The comparison as Markdown (summary.md)."""
    criteria = comparison['criteria']
    lines = [
        f"## {comparison['label']} beside the prototype's measurements (sect. 7)",
        '',
        'Parameters: ' + ', '.join(f'{name} = {value:.6g}' for name, value in comparison['model'].items()) + '.',
        'Evaluated at the same periods in seconds and at its nominal voltage; V in the dimensionless units',
        'of Table 1 (omega T, V c / (F0 omega)).',
        '',
        '| omega*T / 2pi | extreme | model V | at tau | measured (Table 2) | relative error |',
        '|---|---|---|---|---|---|',
    ]
    for row in comparison['table2']:
        lines.append(f"| {row['omega_T_2pi']:.2f} | {row['extreme']} | {row['model']:+.4f} | "
                     f"{row['model_duty']:.3f} | {row['paper']:+.3f} +- {row['paper_uncertainty']:g} | "
                     f"{row['relative_error']:+.1%} |")
    lines += ['', '| omega*T / 2pi | model tau_c (zero of V(tau) nearest 1/2) | measured (Table 3) | error |',
              '|---|---|---|---|']
    for row in comparison['tau_c']:
        lines.append(f"| {row['omega_T_2pi']:.2f} | {row['model']:.4f} | {row['paper']:.5f} +- "
                     f"{row['paper_standard_error']:g} | {row['error']:+.4f} |")
    lines += ['', '| tau | model sign changes of V(omega*T), omega*T / 2pi | nearest | measured (sect. 7.2) | '
              'error |', '|---|---|---|---|---|']
    for row in comparison['sign_changes']:
        found = ', '.join(f'{value:.3f}' for value in row['all_model_2pi']) or 'none'
        lines.append(f"| {row['duty']:g} | {found} | {row['model_2pi']:.3f} | {row['paper_2pi']:.2f} | "
                     f"{row['error_2pi']:+.3f} |")
    lines += ['', f"Table 2 within {criteria['table2_relative_tolerance']:.0%}: "
                  f"{'yes' if criteria['table2_met'] else 'no'} (worst {criteria['worst_table2_relative_error']:.1%}); "
                  f"both sign changes within {criteria['sign_change_tolerance_2pi']:g} * 2 pi: "
                  f"{'yes' if criteria['sign_changes_met'] else 'no'} "
                  f"(worst {criteria['worst_sign_change_error_2pi']:.3f} * 2 pi).", '']
    return lines
