"""Velocity maps of measurements: V(T, tau) interpolated from measured points where no model fits (no rclpy).

A measured map is a capsubot_controller VelocityMap without a model: V known only inside what the
points cover, and the cost the on-time per metre (s/m: duty / |V|; the energy is not measured, and
at a fixed on-voltage the coil's energy grows with the on-time). Its model_params are null.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from capsubot_calibration.points import MeasuredPoints
from capsubot_controller.map_format import SOURCE_MEASURED
from capsubot_controller.map_grid import MapGrid
from capsubot_controller.velocity_map import VelocityMap, check_amplitude, code_version, utc_now


def build_measured(points: MeasuredPoints, grid: MapGrid | None = None, *, amplitude: float | None = None,
                   sources: Sequence[str] = ()) -> VelocityMap:
    """A map interpolated from measured average velocities .

    The points at one on-voltage (`amplitude`, V; by default the one all the
    points share) give V at the grid points by linear interpolation: over
    the triangles between the points (in period scaled to the grid's span,
    and duty) when they cover an area, along the sweep when they lie on one
    period (a duty sweep) or one duty (a period sweep: the grid points
    nearest that duty at each period). Grid points outside are unknown
    (`converged` False) and never chosen. Repeated points are averaged
    (weighted by 1/uncertainty^2 where all have one). sources: what the
    points came from, recorded in the file. ValueError for unusable points.
    """
    grid = MapGrid() if grid is None else grid
    amplitudes = np.unique(np.round(points.amplitude, 9))
    if amplitude is None:
        if amplitudes.size != 1:
            raise ValueError(f'the points are at several on-voltages ({", ".join(f"{a:g}" for a in amplitudes)} V): '
                             'a map is for one; choose it with amplitude (--amplitude)')
        amplitude = float(amplitudes[0])
    amplitude = check_amplitude(amplitude)
    chosen = np.flatnonzero(np.isclose(points.amplitude, amplitude, rtol=1e-9, atol=0.0))
    if chosen.size == 0:
        raise ValueError(f'no points at {amplitude:g} V (the points are at '
                         f'{", ".join(f"{a:g}" for a in amplitudes)} V)')
    period, duty, velocity = _average_repeats(points, chosen)
    if period.size < 2:
        raise ValueError('a measured map needs at least 2 distinct points (T, tau)')
    period_steps, on_steps = grid.points()
    grid_period = period_steps * grid.step
    grid_duty = on_steps / period_steps
    span = max(grid.period_max - grid.period_min, grid.step)
    estimate, method = _interpolate(period / span, duty, velocity, grid_period / span, grid_duty,
                                    period_steps, grid, period, duty)
    known = np.isfinite(estimate)
    if not known.any():
        raise ValueError('the measured points cover no point of the map grid '
                         f'(periods {grid.period_min:g}..{grid.period_max:g} s on the {grid.step:g} s step)')
    moving = known & (estimate != 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        cost = np.where(moving, grid_duty / np.abs(np.where(moving, estimate, 1.0)), np.inf)
    arrays = {
        'period_steps': period_steps,
        'on_steps': on_steps,
        'period': grid_period,
        'duty': grid_duty,
        'velocity': estimate,
        'converged': known,
        'periods_to_converge': np.zeros(grid.size, dtype=np.int64),
        'residual': np.zeros(grid.size),
        'energy_per_metre': np.where(known, cost, np.nan),
    }
    source = {'kind': SOURCE_MEASURED, 'from': [str(name) for name in sources], 'points': int(period.size),
              'interpolation': method, 'cost': 'on-time per metre (s/m), duty / |V|'}
    return VelocityMap(grid=grid, params=None, amplitude=amplitude, arrays=arrays, code_version=code_version(),
                       created=utc_now(), source=source)


def _average_repeats(points: MeasuredPoints, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(period, duty, V) of the distinct points, repeats averaged (1/sigma^2 weights if all have sigma)."""
    keys = np.column_stack([np.round(points.period[chosen], 12), np.round(points.duty[chosen], 12)])
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sigma = points.uncertainty[chosen]
    weights = 1.0 / sigma ** 2 if np.all(np.isfinite(sigma)) else np.ones(chosen.size)
    total = np.bincount(inverse, weights=weights)
    velocity = np.bincount(inverse, weights=weights * points.velocity[chosen]) / total
    return unique[:, 0], unique[:, 1], velocity


def _interpolate(x, y, values, grid_x, grid_y, period_steps, grid: MapGrid, period, duty):
    """Linear interpolation of values at (x, y) onto the grid points; NaN outside. Returns (V, method)."""
    if np.ptp(x) <= 1e-12 and np.ptp(y) > 0:  # one period: a duty sweep
        on_period = np.isclose(grid_x, x[0], rtol=0.0, atol=1e-3 * grid.step / max(
            grid.period_max - grid.period_min, grid.step))  # the sweep's period, if it is on the grid
        order = np.argsort(y)
        inside = on_period & (grid_y >= y[order[0]] - 1e-12) & (grid_y <= y[order[-1]] + 1e-12)
        estimate = np.full(grid_x.size, np.nan)
        estimate[inside] = np.interp(grid_y[inside], y[order], values[order])
        return estimate, f'linear in duty along the sweep at T = {period[0]:.6g} s'
    if np.ptp(y) <= 1e-12 and np.ptp(x) > 0:  # one duty: a period sweep
        nearest = np.abs(grid_y - y[0]) <= 0.5 / period_steps + 1e-12
        order = np.argsort(x)
        inside = nearest & (grid_x >= x[order[0]] - 1e-12) & (grid_x <= x[order[-1]] + 1e-12)
        estimate = np.full(grid_x.size, np.nan)
        estimate[inside] = np.interp(grid_x[inside], x[order], values[order])
        return estimate, (f'linear in period along the sweep at duty {duty[0]:.6g} (the nearest whole '
                          'on-step at each period)')
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import QhullError

    try:
        interpolator = LinearNDInterpolator(np.column_stack([x, y]), values, fill_value=np.nan)
    except (QhullError, ValueError):
        raise ValueError('the measured points lie on a line that is neither one period nor one duty; '
                         'add points off it') from None
    return (np.asarray(interpolator(np.column_stack([grid_x, grid_y])), dtype=np.float64),
            'linear over the triangles between the points (Delaunay, period scaled to the grid span)')
