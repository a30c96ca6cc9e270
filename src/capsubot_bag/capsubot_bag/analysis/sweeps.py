"""Analysis of recordings as in the paper's sect. 7 (no rclpy).

From the tracking topic (capsubot_msgs/Tracking: housing and core positions, m,
stamped with the exposure time) and the applied schedules
(capsubot_msgs/VoltageSchedule: from `start_time` on, `period` s, `duty`,
`amplitude` V, `output_enabled`), the recording is cut into stretches of
constant command. In each, after a settling time, the average velocity is
measured as the paper does, V = x_t / t (housing displacement over the time,
taken over whole PWM periods), and also as the least-squares slope of the
housing position sampled once per period (stroboscopically, which removes the
motion within a period), with its standard error.

A sweep (several duties at one period, or several periods at one duty) gives the
curve V(tau) or V(T) (the paper's Figs. 7, 9, 10), with the model's steady-state
curve over it when capsubot_sim is installed, the fit of eq. (15)
V = A sin(pi (tau - tau_c) / omega_s) by Levenberg-Marquardt with standard
errors and 95 % confidence intervals (Table 3), and the central-symmetry check
of sect. 7.1.1 (tau_c against 0.5, and V(tau) + V(1 - tau) on the data).
Every number is SI unless named *_dimensionless (the paper's V c / (F omega)
and omega T).

Messages are decoded by the schemas stored in the bag (mcap-ros2-support), so
bags from `ros2 bag record` work too; cut (hard-killed) bags are read up to the
cut.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import pathlib
import struct
from typing import Iterable, Sequence

import numpy as np
from scipy import optimize, stats

from capsubot_common import names

from . import rosbag2

TRACKING_TOPIC = names.qualify(names.TRACKING)  # the root namespace's; --namespace: qualify()
SCHEDULE_TOPIC = names.qualify(names.SCHEDULE)
CONFIDENCE = 0.95
MIN_SWEEP_POINTS = 3
# Whole PWM periods a stretch must span to count as a measured point (measured_points).
MIN_POINT_PERIODS = 3
MIN_FIT_POINTS = 4


# -- loading -------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Command:
    """A schedule as applied: from `start` (s) on, `period` (s), `duty`, `amplitude` (V)."""

    start: float
    period: float
    duty: float
    amplitude: float
    output_enabled: bool
    sequence: int = 0
    reason: str = ''

    @property
    def driving(self) -> bool:
        """True when the solenoid is driven (output on, amplitude > 0, a period)."""
        return self.output_enabled and self.amplitude > 0.0 and self.period > 0.0 and 0.0 < self.duty < 1.0

    def same_command(self, other: 'Command') -> bool:
        if self.driving != other.driving:
            return False
        if not self.driving:
            return True
        return (math.isclose(self.period, other.period, rel_tol=1e-9)
                and math.isclose(self.duty, other.duty, rel_tol=1e-9)
                and math.isclose(self.amplitude, other.amplitude, rel_tol=1e-9))


@dataclasses.dataclass
class Recording:
    """Tracking samples (s, m) in time order and the commands in start order."""

    time: np.ndarray
    housing: np.ndarray
    core: np.ndarray
    commands: list[Command]


def _stamp_s(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def decoded_messages(path, topics: Iterable[str]):
    """(topic, log time ns, decoded message) of a bag, decoded with the bag's own schemas."""
    from mcap_ros2._dynamic import generate_dynamic

    definitions = rosbag2.message_definitions(path)
    decoders = {}
    for message in rosbag2.read_messages(path, topics):
        decoder = decoders.get(message.type)
        if decoder is None:
            if message.type not in definitions:
                raise rosbag2.BagError(f'{path}: no schema for {message.type}')
            decoder = generate_dynamic(message.type, definitions[message.type])[message.type]
            decoders[message.type] = decoder
        try:
            decoded = decoder(message.data)
        except Exception as error:  # whatever the generated decoder raises on bad bytes
            raise rosbag2.BagError(f'{path}: a {message.type} message on {message.topic} (log time '
                                   f'{message.log_time} ns) does not decode: {error!r}') from None
        yield message.topic, message.log_time, decoded


def load_recording(path, tracking_topic: str = TRACKING_TOPIC,
                   schedule_topic: str = SCHEDULE_TOPIC) -> Recording:
    """Tracking and schedules of a bag; raises BagError if either topic is missing."""
    samples = []
    commands = []
    for topic, _, message in decoded_messages(path, [tracking_topic, schedule_topic]):
        if topic == tracking_topic:
            samples.append((_stamp_s(message.header.stamp), message.housing, message.core))
        else:
            commands.append(Command(
                start=_stamp_s(message.start_time), period=float(message.period),
                duty=float(message.duty), amplitude=float(message.amplitude),
                output_enabled=bool(message.output_enabled), sequence=int(message.sequence),
                reason=str(message.reason)))
    if not samples:
        raise rosbag2.BagError(f'{path} has no message on {tracking_topic}')
    if not commands:
        raise rosbag2.BagError(f'{path} has no message on {schedule_topic}')
    data = np.array(sorted(samples), dtype=float)
    commands.sort(key=lambda c: (c.start, c.sequence))
    return Recording(data[:, 0], data[:, 1], data[:, 2], commands)


# -- stretches and velocities -------------------------------------------------------

@dataclasses.dataclass
class VelocityEstimate:
    """Average velocity over [t_start, t_end] (s), the window after settling.

    velocity: x_t / t over whole periods (m/s); velocity_uncertainty: its standard
    uncertainty from the scatter of the once-per-period positions about their line
    (sqrt(2) s / t, m/s); slope and slope_stderr: least-squares slope of those
    positions and its standard error (m/s); periods: whole periods in the window
    (0 for a stopped output, where the raw samples are used instead).
    """

    t_start: float
    t_end: float
    displacement: float
    velocity: float
    velocity_uncertainty: float
    slope: float
    slope_stderr: float
    periods: int
    samples: int


def _line_fit(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float]:
    """(slope, its standard error, residual standard deviation) of x against t."""
    if len(t) < 3:
        return math.nan, math.nan, math.nan
    result = stats.linregress(t, x)
    residual = x - (result.intercept + result.slope * t)
    residual_std = math.sqrt(float(residual @ residual) / (len(t) - 2))
    return float(result.slope), float(result.stderr), residual_std


def measure_velocity(time: np.ndarray, position: np.ndarray, t_start: float, t_end: float,
                     period: float | None) -> VelocityEstimate | None:
    """Average velocity of `position` (m) sampled at `time` (s) in [t_start, t_end].

    With a period (s) the window is cut to whole periods and positions are
    interpolated at the period boundaries; without one (stopped output) the raw
    samples are used. None when the window holds no whole period or too few samples.
    """
    inside = (time >= t_start) & (time <= t_end)
    if np.count_nonzero(inside) < 2:
        return None
    t_start = max(t_start, float(time[inside][0])) if period is None else t_start
    if period is not None and period > 0.0:
        periods = int(math.floor((t_end - t_start) / period + 1e-9))
        if periods < 1 or t_start < time[0]:
            return None
        boundaries = t_start + period * np.arange(periods + 1)
        strobe = np.interp(boundaries, time, position)
        duration = boundaries[-1] - boundaries[0]
        displacement = float(strobe[-1] - strobe[0])
        slope, slope_stderr, residual_std = _line_fit(boundaries, strobe)
    else:
        periods = 0
        t_window, x_window = time[inside], position[inside]
        duration = float(t_window[-1] - t_window[0])
        if duration <= 0.0:
            return None
        displacement = float(x_window[-1] - x_window[0])
        slope, slope_stderr, residual_std = _line_fit(t_window, x_window)
        boundaries = t_window
    velocity = displacement / duration
    return VelocityEstimate(
        t_start=float(boundaries[0]), t_end=float(boundaries[-1]), displacement=displacement,
        velocity=velocity, velocity_uncertainty=math.sqrt(2.0) * residual_std / duration,
        slope=slope, slope_stderr=slope_stderr, periods=periods,
        samples=int(np.count_nonzero(inside)))


@dataclasses.dataclass
class Stretch:
    """A stretch of constant command from `start` to `end` (s) and its measured velocity."""

    index: int
    start: float
    end: float
    command: Command
    estimate: VelocityEstimate | None

    def row(self) -> dict:
        """Flat table row (SI; NaN where not measured)."""
        estimate = self.estimate
        nan = math.nan
        return {
            'stretch': self.index,
            'start_s': self.start,
            'end_s': self.end,
            'driving': self.command.driving,
            'period_s': self.command.period if self.command.driving else nan,
            'duty': self.command.duty if self.command.driving else nan,
            'amplitude_V': self.command.amplitude if self.command.driving else 0.0,
            'window_start_s': estimate.t_start if estimate else nan,
            'window_end_s': estimate.t_end if estimate else nan,
            'periods': estimate.periods if estimate else 0,
            'displacement_m': estimate.displacement if estimate else nan,
            'velocity_m_s': estimate.velocity if estimate else nan,
            'velocity_uncertainty_m_s': estimate.velocity_uncertainty if estimate else nan,
            'slope_m_s': estimate.slope if estimate else nan,
            'slope_stderr_m_s': estimate.slope_stderr if estimate else nan,
        }


def merge_commands(commands: Sequence[Command]) -> list[Command]:
    """Consecutive commands that are the same (e.g. re-sent) merged into the first one."""
    merged: list[Command] = []
    for command in commands:
        if merged and merged[-1].same_command(command):
            continue
        merged.append(command)
    return merged


def split_stretches(recording: Recording, settle: float = 0.0) -> list[Stretch]:
    """Stretches of constant command, each measured after `settle` seconds (>= 0)."""
    if not settle >= 0.0:
        raise ValueError(f'settle {settle} must be >= 0 s')
    commands = merge_commands(recording.commands)
    last_sample = float(recording.time[-1])
    stretches = []
    for index, command in enumerate(commands):
        end = commands[index + 1].start if index + 1 < len(commands) else last_sample
        if end <= command.start:
            continue
        estimate = measure_velocity(recording.time, recording.housing, command.start + settle, end,
                                    command.period if command.driving else None)
        stretches.append(Stretch(len(stretches), command.start, end, command, estimate))
    return stretches


def measured_points(bag, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                    schedule_topic: str = SCHEDULE_TOPIC, min_periods: int = MIN_POINT_PERIODS):
    """The measured average velocities of a recording as capsubot_sim.identify.MeasuredPoints.

    One point per driving stretch measured over at least min_periods whole
    periods after `settle` s: its period, duty, amplitude, x_t / t and that
    velocity's standard uncertainty (NaN when the scatter gave none).
    Raises ValueError when the bag has no such stretch.
    """
    from capsubot_sim.identify import MeasuredPoints

    stretches = split_stretches(load_recording(bag, tracking_topic, schedule_topic), settle)
    chosen = [s for s in stretches if s.command.driving and s.estimate is not None
              and s.estimate.periods >= min_periods and math.isfinite(s.estimate.velocity)]
    if not chosen:
        raise ValueError(f'{bag}: no driving stretch measured over {min_periods} or more whole periods '
                         f'(after settling {settle:g} s)')
    uncertainty = [s.estimate.velocity_uncertainty for s in chosen]
    return MeasuredPoints(
        period=[s.command.period for s in chosen], duty=[s.command.duty for s in chosen],
        amplitude=[s.command.amplitude for s in chosen], velocity=[s.estimate.velocity for s in chosen],
        uncertainty=[u if math.isfinite(u) and u > 0.0 else math.nan for u in uncertainty],
        origin=tuple(f'{pathlib.Path(bag).name} stretch {s.index}' for s in chosen))


# -- sweeps, eq. (15) ----------------------------------------------------------------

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
    measured = [s for s in stretches if s.command.driving and s.estimate is not None]
    sweeps = []
    for kind, fixed_of, x_of in (('duty', lambda c: c.period, lambda c: c.duty),
                                 ('period', lambda c: c.duty, lambda c: c.period)):
        groups: dict[tuple[float, float], list[Stretch]] = {}
        for stretch in measured:
            key = (round(fixed_of(stretch.command), 9), round(stretch.command.amplitude, 9))
            groups.setdefault(key, []).append(stretch)
        for (fixed, amplitude), members in groups.items():
            if len({round(x_of(s.command), 9) for s in members}) < MIN_SWEEP_POINTS:
                continue
            members = sorted(members, key=lambda s: x_of(s.command))
            sweeps.append(Sweep(
                kind, fixed, amplitude,
                np.array([x_of(s.command) for s in members]),
                np.array([s.estimate.velocity for s in members]),
                np.array([s.estimate.velocity_uncertainty for s in members])))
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
    def from_dict(cls, data: dict) -> 'Eq15Fit':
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


def fit_eq15(tau: Sequence[float], velocity: Sequence[float]) -> Eq15Fit:
    """Fit eq. (15) to (tau, V) by Levenberg-Marquardt (scipy curve_fit, method 'lm')."""
    tau = np.asarray(tau, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    keep = np.isfinite(tau) & np.isfinite(velocity)
    tau, velocity = tau[keep], velocity[keep]
    n = len(tau)
    if n < MIN_FIT_POINTS:
        raise ValueError(f'eq. (15) has 3 parameters: {n} points given, at least {MIN_FIT_POINTS} needed')
    p0 = _initial_guess(tau, velocity)
    popt, pcov = optimize.curve_fit(eq15, tau, velocity, p0=p0, method='lm', maxfev=20000)
    if popt[2] < 0.0:
        # (A, tau_c, -w) is the same curve as (-A, tau_c, w): report w > 0.
        flip = np.diag([-1.0, 1.0, -1.0])
        popt, pcov = flip @ popt, flip @ pcov @ flip
    dof = n - 3
    residual = velocity - eq15(tau, *popt)
    residual_std = math.sqrt(float(residual @ residual) / dof)
    stderr = np.sqrt(np.clip(np.diag(pcov), 0.0, None))
    t_value = float(stats.t.ppf(0.5 + CONFIDENCE / 2.0, dof))
    names = ('A', 'tau_c', 'omega_s')
    return Eq15Fit(
        amplitude=float(popt[0]), tau_c=float(popt[1]), omega_s=float(popt[2]),
        stderr={k: float(e) for k, e in zip(names, stderr)},
        ci95={k: (float(v - t_value * e), float(v + t_value * e)) for k, v, e in zip(names, popt, stderr)},
        n=n, dof=dof, residual_std=residual_std, covariance=np.asarray(pcov).tolist())


def central_symmetry(fit: Eq15Fit, tau: Sequence[float] | None = None,
                     velocity: Sequence[float] | None = None) -> dict:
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


def sign_changes(x: Sequence[float], velocity: Sequence[float]) -> list[float]:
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


# -- tables ---------------------------------------------------------------------------

def _format(value) -> str:
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if math.isnan(value):
            return ''
        # Times since the epoch (real-time recordings) keep their milliseconds.
        return f'{value:.3f}' if abs(value) >= 1e4 else f'{value:.6g}'
    return str(value)


def markdown_table(rows: Sequence[dict]) -> str:
    """A markdown table of rows (dicts with the same keys)."""
    if not rows:
        return '(no rows)\n'
    keys = list(rows[0])
    lines = ['| ' + ' | '.join(keys) + ' |', '|' + '|'.join('---' for _ in keys) + '|']
    lines += ['| ' + ' | '.join(_format(row[k]) for k in keys) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def csv_text(rows: Sequence[dict]) -> str:
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return buffer.getvalue()


def table3(fits: Sequence[tuple[float, Eq15Fit]]) -> str:
    """Eq. (15) fits laid out as the paper's Table 3 (markdown): per period T (s), the
    values, standard errors and 95 % intervals of tau_c, omega_s and A (m/s)."""
    lines = ['|  | T (s) | tau_c | omega_s | A (m/s) |', '|---|---|---|---|---|']
    for period, fit in fits:
        lines.append(f'| Value | {period:.6g} | {fit.tau_c:.5f} | {fit.omega_s:.5f} | {fit.amplitude:.5g} |')
        lines.append(f'| Std. error | Fixed | {fit.stderr["tau_c"]:.5f} | {fit.stderr["omega_s"]:.5f} | '
                     f'{fit.stderr["A"]:.3g} |')
        ci = fit.ci95
        lines.append(f'| 95 % CI | Fixed | [{ci["tau_c"][0]:.5f}, {ci["tau_c"][1]:.5f}] | '
                     f'[{ci["omega_s"][0]:.5f}, {ci["omega_s"][1]:.5f}] | '
                     f'[{ci["A"][0]:.4g}, {ci["A"][1]:.4g}] |')
    return '\n'.join(lines) + '\n'


# -- plots ----------------------------------------------------------------------------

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
    ax_command.step(starts, [s.command.duty if s.command.driving else 0.0 for s in stretches],
                    where='post', label='duty')
    ax_command.set_ylabel('duty')
    twin = ax_command.twinx()
    twin.step(starts, [s.command.period if s.command.driving else math.nan for s in stretches],
              where='post', color='C2', label='period')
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


# -- the whole analysis ------------------------------------------------------------------

def _json_safe(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.floating, np.integer)):
        return _json_safe(value.item())
    return value


def analyze_sweep(sweep: Sweep, model: bool = True, params=None) -> dict:
    """Numbers of one sweep: points, eq. (15) fit and symmetry (duty sweeps), sign
    changes, the model curve; with the fit's A and the period in the paper's units
    when the model parameters are known."""
    result = {
        'kind': sweep.kind, 'label': sweep.label, 'fixed': sweep.fixed, 'amplitude_V': sweep.amplitude,
        'points': [{'x': float(x), 'velocity_m_s': float(v), 'uncertainty_m_s': float(u)}
                   for x, v, u in zip(sweep.x, sweep.velocity, sweep.uncertainty)],
        'sign_changes': sign_changes(sweep.x, sweep.velocity),
        'fit': None, 'symmetry': None, 'model': None,
    }
    curve = model_curve(sweep, params=params) if model else None
    result['model'] = curve
    if sweep.kind == 'duty' and len(sweep.x) >= MIN_FIT_POINTS:
        fit = fit_eq15(sweep.x, sweep.velocity)
        result['fit'] = fit.as_dict()
        result['symmetry'] = central_symmetry(fit, sweep.x, sweep.velocity)
        if curve is not None:
            result['fit']['A_dimensionless'] = fit.amplitude / curve['velocity_scale_m_s']
            result['fit']['period_dimensionless'] = sweep.fixed * curve['omega_rad_s']
    return result


def default_output_dir(bag) -> pathlib.Path:
    """<bag>_analysis next to the bag directory (or .mcap file)."""
    bag = pathlib.Path(bag)
    stem = bag.stem if bag.suffix == '.mcap' else bag.name
    return bag.with_name(stem + '_analysis')


def analyze_bag(bag, out_dir=None, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                schedule_topic: str = SCHEDULE_TOPIC, plots: bool = True, model: bool = True,
                params=None, namespace: str = names.ROOT) -> dict:
    """Analyse a bag: stretches (table), sweeps (curves, fits, symmetry); writes
    stretches.csv/.md, table3.md, report.json and PNGs to out_dir; returns the report.

    params: the model of the curves (capsubot_sim.model.ModelParams; Table 1 by default).
    namespace: the robot's (its state and tracking gaps, its recorder's drop report)."""
    recording = load_recording(bag, tracking_topic, schedule_topic)
    stretches = split_stretches(recording, settle)
    rows = [s.row() for s in stretches]
    sweeps = find_sweeps(stretches)
    sweep_results = [analyze_sweep(s, model, params) for s in sweeps]
    out = pathlib.Path(out_dir) if out_dir is not None else default_output_dir(bag)
    out.mkdir(parents=True, exist_ok=True)
    fits = [(s.fixed, Eq15Fit.from_dict(r['fit'])) for s, r in zip(sweeps, sweep_results) if r['fit']]
    files = {'stretches_csv': str(out / 'stretches.csv'), 'stretches_md': str(out / 'stretches.md'),
             'report_json': str(out / 'report.json')}
    (out / 'stretches.csv').write_text(csv_text(rows), encoding='utf-8')
    (out / 'stretches.md').write_text(markdown_table(rows), encoding='utf-8')
    if fits:
        (out / 'table3.md').write_text(table3(fits), encoding='utf-8')
        files['table3_md'] = str(out / 'table3.md')
    if plots:
        plot_timeline(recording, stretches, out / 'timeline.png')
        files['timeline_png'] = str(out / 'timeline.png')
        for index, (sweep, result) in enumerate(zip(sweeps, sweep_results)):
            name = f'sweep_{index}_{sweep.kind}.png'
            fit = Eq15Fit.from_dict(result['fit']) if result['fit'] else None
            plot_sweep(sweep, out / name, fit, result['model'])
            files[f'sweep_{index}_png'] = str(out / name)
    report = _json_safe({
        'bag': str(bag), 'tracking_topic': tracking_topic, 'schedule_topic': schedule_topic,
        'settle_s': settle, 'samples': int(len(recording.time)),
        'commands': len(recording.commands), 'stretches': rows, 'sweeps': sweep_results,
        'files': files, 'recording': recording_health(
            bag, [names.qualify(t, namespace) for t in (names.STATE, names.TRACKING)], namespace),
    })
    (out / 'report.json').write_text(json.dumps(report, indent=2), encoding='utf-8')
    return report


def summary_text(report: dict) -> str:
    """Human-readable summary of a report: the stretch table and Table 3."""
    parts = [f'# Analysis of {report["bag"]} (settle {report["settle_s"]} s)\n',
             markdown_table([{k: (math.nan if v is None else v) for k, v in row.items()}
                             for row in report['stretches']])]
    for sweep in report['sweeps']:
        parts.append(f'\n## {sweep["label"]}, {sweep["amplitude_V"]:.4g} V\n')
        if sweep['sign_changes']:
            parts.append('V changes sign at ' + ', '.join(f'{x:.5g}' for x in sweep['sign_changes']) + '\n')
        fit = sweep['fit']
        if fit:
            parts.append(table3([(sweep['fixed'], Eq15Fit.from_dict(fit))]))
            symmetry = sweep['symmetry']
            parts.append(f'central symmetry: tau_c - 0.5 = {symmetry["deviation_from_half"]:+.5f} '
                         f'({symmetry["deviation_in_stderr"]:+.2f} std. errors); 0.5 '
                         f'{"is" if symmetry["half_within_ci95"] else "is not"} within the 95 % interval\n')
    if report.get('recording'):
        parts.append(health_text(report['recording']))
    for name, path in report['files'].items():
        parts.append(f'{name}: {path}\n')
    return ''.join(parts)


# -- velocity commands against achieved velocity (capsubot demo) --------------------------

CMD_VEL_TOPIC = names.qualify(names.CMD_VEL)
CONTROLLER_STATUS_TOPIC = names.qualify(names.CONTROLLER_STATUS)


@dataclasses.dataclass
class TrackingReport:
    """Commanded (/cmd_vel linear.x) against measured velocity per stretch of constant command.

    rows: table rows (SI); markdown: the table; files: paths written; as_dict(): JSON form.
    """

    bag: str
    settle: float
    rows: list
    markdown: str
    files: list

    def as_dict(self) -> dict:
        return _json_safe({'bag': self.bag, 'settle_s': self.settle, 'rows': self.rows,
                           'files': self.files})


def velocity_commands(path, topic: str = CMD_VEL_TOPIC,
                      status_topic: str = CONTROLLER_STATUS_TOPIC) -> list[tuple[float, float]]:
    """(s, m/s) of each change of the velocity command, repeats of the same value merged.

    From the controller's status when the bag has it: its header stamp says when
    the controller took the command (the recorder's log time is when a message
    reached the recorder, which under load can be a DDS repair later: seconds).
    Without a controller, from /cmd_vel: Twist has no stamp, so its log time
    (simulated time when it recorded with use_sim_time, the clock of the
    tracking stamps).
    """
    commands: list[tuple[float, float]] = []
    statuses = sorted((_stamp_s(m.header.stamp), float(m.commanded_velocity))
                      for _, _, m in decoded_messages(path, [status_topic]))
    if statuses:
        changes = [(t, value) for t, value in statuses if math.isfinite(value)]
    else:
        changes = [(log_time * 1e-9, float(m.linear.x))
                   for _, log_time, m in decoded_messages(path, [topic])]
    for t, value in changes:
        if commands and commands[-1][1] == value:
            continue
        commands.append((t, value))
    return commands


def output_changes(path, topic: str = SCHEDULE_TOPIC) -> list[tuple[float, bool, str]]:
    """(start s, output_enabled, reason) of every schedule in the bag, in start order (none if absent)."""
    return sorted((_stamp_s(m.start_time), bool(m.output_enabled), str(m.reason))
                  for _, _, m in decoded_messages(path, [topic]))


@dataclasses.dataclass(frozen=True)
class CommandStretch:
    """A stretch of one velocity command: [start, end] (s) and what ended it."""

    start: float
    end: float
    commanded: float
    ended_by: str


def command_stretches(commands: Sequence[tuple[float, float]],
                      schedules: Sequence[tuple[float, bool, str]],
                      last_sample: float) -> list[CommandStretch]:
    """Cut the time into stretches of constant velocity command (s, m/s).

    A stretch ends at the next command, or earlier where the output went off
    for good: for a moving command, at the first output-off after the last
    output-on of the stretch (a watchdog or fault the output came back from is
    part of the stretch; a stretch in which the output never came on keeps its
    whole length, so a command the suite did not follow shows as such); for
    the final stop command, at the output-off that closed the run (deactivate,
    shutdown). Only a stretch that nothing ended runs to the last tracking
    sample, and says so ('end of recording').
    """
    stretches = []
    for index, (start, commanded) in enumerate(commands):
        following = commands[index + 1][0] if index + 1 < len(commands) else math.inf
        inside = [(t, on, reason) for t, on, reason in schedules if start < t < following]
        end, ended_by = following, 'next command'
        if commanded != 0.0:
            last_on = max((t for t, on, _ in inside if on), default=None)
            if last_on is not None:
                off = next(((t, reason) for t, on, reason in inside if not on and t > last_on), None)
                if off is not None:
                    end, ended_by = off[0], f'output off ({off[1]})'
        elif following == math.inf:
            off = next(((t, reason) for t, on, reason in inside if not on and reason != 'stop'),
                       None)
            if off is not None:
                end, ended_by = off[0], f'output off ({off[1]})'
        if end == math.inf:  # nothing ended it
            end, ended_by = last_sample, 'end of recording'
        elif end > last_sample:  # ended after the last sample: measured up to that sample
            end = last_sample
        if end > start:
            stretches.append(CommandStretch(start, end, commanded, ended_by))
    return stretches


def command_tracking_report(bag, out_dir=None, settle: float = 0.0, cmd_topic: str = CMD_VEL_TOPIC,
                            tracking_topic: str = TRACKING_TOPIC, plots: bool = True,
                            status_topic: str = CONTROLLER_STATUS_TOPIC) -> TrackingReport:
    """Per stretch of constant velocity command: commanded, measured x_t/t (after `settle` s),
    its uncertainty and the least-squares slope; writes tracking.csv/.md/.json and a PNG.

    Stretches end as command_stretches() says (never at the end of the bag while
    a command or an output-off ends them)."""
    if not settle >= 0.0:
        raise ValueError(f'settle {settle} must be >= 0 s')
    samples = [(_stamp_s(m.header.stamp), m.housing)
               for _, _, m in decoded_messages(bag, [tracking_topic])]
    if not samples:
        raise rosbag2.BagError(f'{bag} has no message on {tracking_topic}')
    commands = velocity_commands(bag, cmd_topic, status_topic)
    if not commands:
        raise rosbag2.BagError(f'{bag} has no message on {cmd_topic}')
    data = np.array(sorted(samples), dtype=float)
    time_s, housing = data[:, 0], data[:, 1]
    rows = []
    for stretch in command_stretches(commands, output_changes(bag), float(time_s[-1])):
        estimate = measure_velocity(time_s, housing, stretch.start + settle, stretch.end, None)
        measured = estimate.velocity if estimate else math.nan
        commanded = stretch.commanded
        rows.append({
            'stretch': len(rows), 'start_s': stretch.start, 'end_s': stretch.end,
            'ended_by': stretch.ended_by, 'commanded_m_s': commanded, 'measured_m_s': measured,
            'uncertainty_m_s': estimate.velocity_uncertainty if estimate else math.nan,
            'slope_m_s': estimate.slope if estimate else math.nan,
            'error_m_s': measured - commanded,
            'relative_error': (measured - commanded) / commanded if commanded else math.nan,
        })
    out = pathlib.Path(out_dir) if out_dir is not None else default_output_dir(bag)
    out.mkdir(parents=True, exist_ok=True)
    markdown = markdown_table(rows)
    files = [str(out / 'tracking.csv'), str(out / 'tracking.md'), str(out / 'tracking.json')]
    (out / 'tracking.csv').write_text(csv_text(rows), encoding='utf-8')
    (out / 'tracking.md').write_text(markdown, encoding='utf-8')
    report = TrackingReport(str(bag), settle, rows, markdown, files)
    if plots and rows:
        plot_tracking(time_s, housing, rows, out / 'tracking.png')
        files.append(str(out / 'tracking.png'))
    (out / 'tracking.json').write_text(json.dumps(report.as_dict(), indent=2), encoding='utf-8')
    return report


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
    for row in rows:
        span = [row['start_s'] - t0, row['end_s'] - t0]
        ax_velocity.plot(span, [row['commanded_m_s']] * 2, color='C0',
                         label='commanded' if row['stretch'] == 0 else None)
        if math.isfinite(row['measured_m_s']):
            ax_velocity.plot(span, [row['measured_m_s']] * 2, color='C1', lw=2,
                             label='measured x_t/t' if row['stretch'] == 0 else None)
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


# -- completeness of a recording: stamp gaps of periodic topics, the recorder's drops ---------

PERIODIC_TOPICS = (names.qualify(names.STATE), names.qualify(names.TRACKING))
"""Topics published at a fixed rate with header stamps (the simulator's 1 kHz state and the
240 Hz tracking): a gap in their stamps is a message missing from the recording."""
GAP_FACTOR = 1.5
"""A stamp interval longer than GAP_FACTOR nominal periods is a gap."""
RECORDER_DIAGNOSTIC = 'capsubot_bag: recorder'


@dataclasses.dataclass
class StampGaps:
    """Gaps in the header stamps of one periodic topic.

    period_s: the nominal period, the median stamp interval (s); gaps: (stamp before the gap s,
    gap length s, samples missing) for every interval longer than GAP_FACTOR periods;
    missing: samples missing in all; duplicates: repeated stamps.
    """

    topic: str
    messages: int
    first_s: float
    last_s: float
    period_s: float
    gaps: list
    missing: int
    duplicates: int

    @property
    def largest_s(self) -> float:
        return max((g[1] for g in self.gaps), default=0.0)

    def as_dict(self) -> dict:
        return {'topic': self.topic, 'messages': self.messages, 'first_s': self.first_s,
                'last_s': self.last_s, 'period_s': self.period_s, 'gap_count': len(self.gaps),
                'missing': self.missing, 'largest_gap_s': self.largest_s,
                'duplicates': self.duplicates,
                'gaps': [{'after_s': a, 'gap_s': g, 'missing': m} for a, g, m in self.gaps]}


def _starts_with_header(definition: str) -> bool:
    """True when a ros2msg definition's first field is a std_msgs/Header."""
    for line in definition.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            return line.split()[0] in ('std_msgs/Header', 'Header', 'std_msgs/msg/Header')
    return False


def header_stamps(path, topic: str) -> np.ndarray | None:
    """Header stamps (ns, in recording order) of a topic whose messages start with a
    std_msgs/Header; None if the topic is not in the bag or has no header."""
    types = {t.name: t.type for t in rosbag2.read_topics(path)}
    if topic not in types:
        return None
    definitions = rosbag2.message_definitions(path)
    if not _starts_with_header(definitions.get(types[topic], '')):
        return None
    stamps = []
    decoder = None
    for message in rosbag2.read_messages(path, [topic]):
        data = message.data
        if len(data) >= 12 and data[0] == 0 and data[1] in (0, 1):  # plain CDR: the stamp is first
            sec, nanosec = struct.unpack_from('<iI' if data[1] else '>iI', data, 4)
        else:
            if decoder is None:
                from mcap_ros2._dynamic import generate_dynamic
                decoder = generate_dynamic(message.type, definitions[message.type])[message.type]
            stamp = decoder(data).header.stamp
            sec, nanosec = stamp.sec, stamp.nanosec
        stamps.append(sec * 1_000_000_000 + nanosec)
    return np.asarray(stamps, dtype=np.int64)


def find_stamp_gaps(topic: str, stamps_ns: np.ndarray, period_s: float | None = None,
                    window: tuple[float, float] | None = None) -> StampGaps | None:
    """Gaps in a periodic topic's stamps (ns), within `window` (s, s) if given; the nominal
    period is the median interval unless given. None with fewer than 3 stamps."""
    stamps = np.sort(np.asarray(stamps_ns, dtype=np.int64))
    if window is not None:
        lo, hi = (int(round(t * 1e9)) for t in window)
        stamps = stamps[(stamps >= lo) & (stamps <= hi)]
    if len(stamps) < 3:
        return None
    steps = np.diff(stamps)
    duplicates = int(np.count_nonzero(steps == 0))
    steps = steps[steps > 0]
    if period_s is None:
        if not len(steps):
            return None
        period_ns = float(np.median(steps))
    else:
        period_ns = float(period_s) * 1e9
    unique = np.unique(stamps)
    intervals = np.diff(unique)
    at = np.nonzero(intervals > GAP_FACTOR * period_ns)[0]
    gaps = [(float(unique[i]) * 1e-9, float(intervals[i]) * 1e-9,
             int(round(intervals[i] / period_ns)) - 1) for i in at]
    return StampGaps(topic, int(len(stamps)), float(stamps[0]) * 1e-9, float(stamps[-1]) * 1e-9,
                     period_ns * 1e-9, gaps, sum(g[2] for g in gaps), duplicates)


def stamp_gaps(path, topics: Sequence[str] = PERIODIC_TOPICS,
               window: tuple[float, float] | None = None) -> list[StampGaps]:
    """StampGaps of each of `topics` the bag holds with header stamps."""
    found = []
    for topic in topics:
        stamps = header_stamps(path, topic)
        if stamps is None:
            continue
        gaps = find_stamp_gaps(topic, stamps, window=window)
        if gaps is not None:
            found.append(gaps)
    return found


def recorder_drops(path, namespace: str | None = None) -> dict | None:
    """The recorder's drop report: from metadata.yaml custom_data (a bag closed whole), else from
    the last recorder status on /diagnostics in the bag (a bag of a killed recorder: up to its
    last second); None if neither is there. Keys: source, topics (per topic received, written,
    dropped, dropped_by_reason), totals. With `namespace`, only a recorder of that namespace
    counts (/diagnostics is global: a bag holds every suite's recorder status)."""
    from .recording import RECORDING_REPORT_KEY
    metadata = rosbag2.read_metadata(path) if pathlib.Path(path).is_dir() else None
    custom = (metadata or {}).get('custom_data') or {}
    if RECORDING_REPORT_KEY in custom:
        try:
            report = json.loads(custom[RECORDING_REPORT_KEY])
        except ValueError as error:
            raise rosbag2.BagError(f'{path}: custom_data {RECORDING_REPORT_KEY} is not JSON: {error}') from None
        return {'source': 'metadata.yaml custom_data', **report}
    last = None
    if '/diagnostics' in {t.name for t in rosbag2.read_topics(path)}:
        for _, _, message in decoded_messages(path, ['/diagnostics']):
            for status in message.status:
                if status.name == RECORDER_DIAGNOSTIC and (
                        namespace is None or names.namespace_of(status.hardware_id) == namespace):
                    last = {kv.key: kv.value for kv in status.values}
    if last is None:
        return None
    topics = []
    for key in last:
        if key.endswith(' received') and key.startswith('/'):
            topic = key[:-len(' received')]
            reasons = {k[len(topic) + len(' dropped '):]: int(v) for k, v in last.items()
                       if k.startswith(f'{topic} dropped ')}
            topics.append({'topic': topic, 'received': int(last[key]),
                           'written': int(last.get(f'{topic} written', 0)),
                           'dropped': int(last.get(f'{topic} dropped', 0)), 'dropped_by_reason': reasons})
    totals = {k: int(last.get(k, 0)) for k in ('received', 'written', 'dropped')}
    return {'source': 'last recorder status on /diagnostics (the bag was not closed)',
            'topics': topics, 'totals': totals}


def recording_health(path, topics: Sequence[str] = PERIODIC_TOPICS,
                     namespace: str | None = None) -> dict:
    """What a recording misses: the recorder's drop report and the stamp gaps of periodic topics."""
    return _json_safe({'drops': recorder_drops(path, namespace),
                       'stamp_gaps': [g.as_dict() for g in stamp_gaps(path, topics)]})


def health_text(health: dict, max_gaps: int = 5) -> str:
    """The drop report and the stamp gaps as text (the largest `max_gaps` gaps per topic)."""
    parts = ['\n## Recording completeness\n']
    drops = health.get('drops')
    if drops is None:
        parts.append('recorder drop report: none in this bag (not recorded by capsubot record)\n')
    else:
        totals = drops['totals']
        parts.append(f'recorder ({drops["source"]}): {totals["written"]} of {totals["received"]} '
                     f'received messages written, {totals["dropped"]} dropped\n')
        for topic in drops['topics']:
            if topic['dropped']:
                reasons = ', '.join(f'{k} {v}' for k, v in topic['dropped_by_reason'].items() if v)
                parts.append(f'- {topic["topic"]}: dropped {topic["dropped"]} ({reasons})\n')
    for gaps in health.get('stamp_gaps', []):
        line = (f'{gaps["topic"]}: {gaps["messages"]} stamps every {gaps["period_s"] * 1e3:.4g} ms over '
                f'{gaps["last_s"] - gaps["first_s"]:.3f} s; ')
        if not gaps['gap_count']:
            parts.append(line + 'no gap\n')
            continue
        parts.append(line + f'{gaps["gap_count"]} gap{"s" if gaps["gap_count"] > 1 else ""}, {gaps["missing"]} samples missing, the largest '
                            f'{gaps["largest_gap_s"] * 1e3:.4g} ms\n')
        for gap in sorted(gaps['gaps'], key=lambda g: -g['gap_s'])[:max_gaps]:
            parts.append(f'  - after {gap["after_s"]:.6f} s: {gap["gap_s"] * 1e3:.4g} ms, '
                         f'{gap["missing"]} missing\n')
    return ''.join(parts)
