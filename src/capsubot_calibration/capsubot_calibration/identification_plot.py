"""The figure of an identification: measured against fitted V, and V over tau (or T) per sweep-like
group of points with the fitted (and starting) model's curves (PNG, matplotlib's Agg backend)."""
from __future__ import annotations

import math
import os
import pathlib

import numpy as np

from capsubot_calibration.identify import Identification, predict
from capsubot_calibration.points import MeasuredPoints
from capsubot_sim.model import ModelParams


def _groups(points: MeasuredPoints) -> list[tuple[str, float, float, np.ndarray]]:
    """(kind 'duty' or 'period', fixed value, amplitude, indices) of sweep-like groups of >= 3 points."""
    groups = []
    used = np.zeros(len(points), dtype=bool)
    for key, kind in ((points.period, 'duty'), (points.duty, 'period')):
        for amplitude in np.unique(points.amplitude):
            rounded = np.round(key, 9)
            for value in np.unique(rounded[(points.amplitude == amplitude) & ~used]):
                index = np.flatnonzero((rounded == value) & (points.amplitude == amplitude) & ~used)
                if index.size >= 3:
                    groups.append((kind, float(value), float(amplitude), index))
                    used[index] = True
    return groups


def plot_identification(points: MeasuredPoints, identification: Identification, path: os.PathLike | str,
                        *, start: ModelParams | None = None, curve_points: int = 41) -> pathlib.Path:
    """Measured against fitted V: a parity plot, and V over tau (or T) per sweep-like group with the
    fitted (and starting) model's curves. Written with matplotlib's Agg backend."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    groups = _groups(points)
    panels = 1 + len(groups)
    columns = min(panels, 3)
    rows = math.ceil(panels / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.8 * rows), squeeze=False)
    axes = axes.ravel()
    error = np.where(np.isfinite(points.uncertainty), points.uncertainty, 0.0)
    parity = axes[0]
    parity.errorbar(identification.predicted, points.velocity, yerr=error, fmt='o', ms=3, lw=0.8)
    span = [float(min(points.velocity.min(), np.nanmin(identification.predicted, initial=np.inf))),
            float(max(points.velocity.max(), np.nanmax(identification.predicted, initial=-np.inf)))]
    parity.plot(span, span, color='grey', lw=0.8)
    parity.set_xlabel('fitted V (m/s)')
    parity.set_ylabel('measured V (m/s)')
    parity.set_title(f'{identification.points} points, RMS {identification.residual_rms_mps:.2g} m/s')
    parity.grid(True, alpha=0.3)
    # More axes than groups (a grid of panels): the ones left over are hidden below.
    for axis, (kind, fixed, amplitude, index) in zip(axes[1:], groups, strict=False):
        x = points.duty[index] if kind == 'duty' else points.period[index]
        if kind == 'duty':
            grid = np.linspace(max(0.01, x.min() - 0.02), min(0.99, x.max() + 0.02), curve_points)
            periods, duties = np.full_like(grid, fixed), grid
            axis.set_xlabel(r'duty $\tau$')
            axis.set_title(f'T = {fixed * 1e3:.4g} ms, {amplitude:g} V', fontsize=10)
        else:
            grid = np.linspace(x.min(), x.max(), curve_points)
            periods, duties = grid, np.full_like(grid, fixed)
            axis.set_xlabel('period T (s)')
            axis.set_title(rf'$\tau$ = {fixed:g}, {amplitude:g} V', fontsize=10)
        curve_set = MeasuredPoints(periods, duties, np.full_like(grid, amplitude), np.zeros_like(grid),
                                   np.full_like(grid, np.nan), ('curve',) * grid.size)
        fitted, _, _ = predict(identification.params, curve_set)  # NaN where the model has no valid motion
        axis.plot(grid, fitted, lw=1.5, label='fitted model')
        if start is not None:
            initial, _, _ = predict(start, curve_set)
            axis.plot(grid, initial, lw=1.0, ls='--', color='grey', label='starting model')
        axis.errorbar(x, points.velocity[index], yerr=error[index], fmt='o', ms=3, lw=0.8, color='black',
                      label='measured')
        axis.axhline(0.0, color='grey', lw=0.5)
        axis.set_ylabel('V (m/s)')
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    for axis in axes[panels:]:
        axis.set_visible(False)
    figure.suptitle('Identification: measured against fitted V over (T, tau)')
    figure.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
