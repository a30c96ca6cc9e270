"""Figures of an analysis (PNG, matplotlib's Agg backend): the timeline of a recording, a sweep with
its fit and model curve, commanded against measured velocity."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .loading import Recording
from .stretches import Stretch
from .sweeps import Eq15Fit, Sweep, eq15


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_timeline(recording: Recording, stretches: Sequence[Stretch], path) -> None:
    """Housing position, measured velocity per stretch and the commands against time (PNG)."""
    plt = _pyplot()
    figure, (ax_position, ax_velocity, ax_command) = plt.subplots(3, 1, sharex=True, figsize=(10, 8))
    t0 = float(recording.time[0])
    ax_position.plot(recording.time - t0, recording.housing, lw=0.8, label='housing')
    ax_position.set_ylabel('position (m)')
    for stretch in stretches:
        if stretch.index % 2:
            for axis in (ax_position, ax_velocity, ax_command):
                axis.axvspan(stretch.start - t0, stretch.end - t0, color='0.92', lw=0)
        if stretch.damaged:
            ax_velocity.axvspan(stretch.start - t0, stretch.end - t0, color='C3', alpha=0.15, lw=0)
        estimate = stretch.estimate
        if estimate is not None:
            ax_velocity.hlines(estimate.velocity, estimate.t_start - t0, estimate.t_end - t0, color='C1')
            ax_velocity.fill_between([estimate.t_start - t0, estimate.t_end - t0],
                                     estimate.velocity - estimate.velocity_uncertainty,
                                     estimate.velocity + estimate.velocity_uncertainty,
                                     color='C1', alpha=0.3, lw=0)
    ax_velocity.axhline(0.0, color='0.5', lw=0.5)
    ax_velocity.set_ylabel('velocity x_t/t (m/s)')
    starts = [s.start - t0 for s in stretches]
    driving = [s.command if s.command is not None and s.command.driving else None for s in stretches]
    ax_command.step(starts, [c.duty if c else 0.0 for c in driving], where='post', label='duty')
    ax_command.set_ylabel('duty')
    twin = ax_command.twinx()
    twin.step(starts, [c.period if c else math.nan for c in driving], where='post', color='C2',
              label='period')
    twin.set_ylabel('period (s)', color='C2')
    ax_command.set_xlabel(f'time since {t0:.3f} s (s)')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_sweep(sweep: Sweep, path, fit: Eq15Fit | None = None, model: dict | None = None) -> None:
    """V against tau or T with uncertainties, the eq. (15) fit and the model curve (PNG)."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(7, 4.5))
    axis.errorbar(sweep.x, sweep.velocity, yerr=np.nan_to_num(sweep.uncertainty), fmt='o', ms=4,
                  capsize=2, label='measured x_t/t')
    if fit is not None:
        dense = np.linspace(0.0, 1.0, 400)
        axis.plot(dense, eq15(dense, fit.amplitude, fit.tau_c, fit.omega_s), label=(
            f'eq. (15): A={fit.amplitude:.3g} m/s, tau_c={fit.tau_c:.4f}, omega_s={fit.omega_s:.4f}'))
    if model is not None:
        axis.plot(model['x'], model['velocity'], '--', label='model (steady state)')
    axis.axhline(0.0, color='0.5', lw=0.5)
    axis.set_xlabel('duty tau' if sweep.kind == 'duty' else 'period T (s)')
    axis.set_ylabel('average velocity V (m/s)')
    axis.set_title(f'{sweep.label}, {sweep.amplitude:.3g} V')
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


VELOCITY_TRACE_WINDOW_S = 0.5
"""Window of the velocity trace in plot_tracking (s): several PWM periods."""


def plot_tracking(time_s: np.ndarray, housing: np.ndarray, rows: Sequence[dict], path) -> None:
    """Housing position, and commanded against measured velocity, over the commanded stretches (PNG).

    The time axis starts at the first command (idle time before it is left out)
    and ends with the last stretch.
    """
    plt = _pyplot()
    figure, (ax_position, ax_velocity) = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
    t0, t_end = rows[0]['start_s'], rows[-1]['end_s']
    shown = (time_s >= t0) & (time_s <= t_end)
    time_s, housing = time_s[shown], housing[shown]
    ax_position.plot(time_s - t0, housing, lw=0.8)
    ax_position.set_ylabel('housing position (m)')
    for number, row in enumerate(rows):
        span = [row['start_s'] - t0, row['end_s'] - t0]
        ax_velocity.plot(span, [row['commanded_m_s']] * 2, color='C0',
                         label='commanded' if number == 0 else None)
        if math.isfinite(row['velocity_m_s']):
            ax_velocity.plot(span, [row['velocity_m_s']] * 2, color='C1', lw=2,
                             label='measured x_t/t' if number == 0 else None)
        if row['damaged']:
            ax_velocity.axvspan(*span, color='C3', alpha=0.15, lw=0,
                                label='damaged: not measured' if number == 0 else None)
    if len(time_s) > 1 and time_s[-1] - time_s[0] > 2 * VELOCITY_TRACE_WINDOW_S:
        # Displacement over a window of several PWM periods: the velocity as it
        # evolves, without the oscillation inside each period.
        half = VELOCITY_TRACE_WINDOW_S / 2
        centres = np.arange(time_s[0] + half, time_s[-1] - half, half / 5)
        trace = (np.interp(centres + half, time_s, housing)
                 - np.interp(centres - half, time_s, housing)) / VELOCITY_TRACE_WINDOW_S
        ax_velocity.plot(centres - t0, trace, color='0.4', lw=0.7,
                         label=f'measured, {VELOCITY_TRACE_WINDOW_S:g} s window')
    ax_velocity.axhline(0.0, color='0.5', lw=0.5)
    ax_velocity.set_ylabel('velocity (m/s)')
    ax_velocity.set_xlabel(f'time since the first command at {t0:.3f} s (s)')
    ax_velocity.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
