"""A recording cut into stretches of constant command, each with its average velocity (paper sect. 7).

In each stretch, after a settling time, the average velocity is measured as the paper
does, V = x_t / t (housing displacement over the time, taken over whole PWM periods), and
also as the least-squares slope of the housing position sampled once per period
(stroboscopically, which removes the motion within a period), with its standard error.
The positions at the period boundaries are interpolated between samples. Where the
samples are sparse for the period (a camera: 60 frames a second film a 74 ms period
4.4 times, and a frame without both markers is missing), that interpolation misses the
vibration within a period by a fraction of its amplitude, and x_t / t, which rests on
two of them, errs by up to a few per cent. There x_t / t is taken from a least-squares
fit to every sample in the window of a line plus a motion of the PWM period
(SPARSE_HARMONICS harmonics): the frames fall at every phase of the period over the
window, so the fit sees the whole vibration and the line its drift.

What a stretch is, the same for every table of a bag (`capsubot analyze`, the demo's):
with velocity commands in the bag (the controller's status by its stamps, else cmd_vel),
a stretch of one velocity command, from the command to the next or to where the output
went off for good, measured over whole periods of the PWM point in effect when there is
one; before the first velocity command (or without any: sweeps, `capsubot pwm`), a
stretch of one applied schedule (re-sent equal schedules merged). Each stretch says what
ended it, its provenance (the topic and numbers of the messages that make it, its times)
and what the recording misses about it:

- damaged, with the reason: schedules missing within it (by the driver's numbering), or
  messages of its defining stream lost where no number locates them (the recorder's
  count): it is not measured, and never merged with a neighbour;
- cut: a gap in the velocity command stream ends a stretch at the last command before
  it and the next begins at the first after it; the driver leaving its active state
  (supply_state: a latch, a deactivation) ends it there;
- flags, measured all the same: PWM commands missing within a schedule stretch (the
  schedule says what ran), tracking samples missing in the window.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

from .loading import Command, Recording


@dataclasses.dataclass
class VelocityEstimate:
    """Average velocity over [t_start, t_end] (s), the window after settling.

    velocity: x_t / t over whole periods (m/s); velocity_uncertainty: its standard
    uncertainty from the scatter of the once-per-period positions about their line
    (sqrt(2) s / t, m/s); slope and slope_stderr: least-squares slope of those
    positions and its standard error (m/s); periods: whole periods in the window
    (0 for a stopped output, where the raw samples are used instead); sparse: the
    samples were too sparse for the period (`sparse_for`), so velocity and its
    uncertainty (standard error) come from the line-plus-periodic fit to every sample.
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
    sparse: bool = False


def sparse_for(time: np.ndarray, period: float) -> bool:
    """Whether samples at `time` (s) are too sparse to interpolate positions at the
    boundaries of `period` (s): fewer than SPARSE_SAMPLES_PER_PERIOD per period."""
    steps = np.diff(time)
    steps = steps[steps > 0.0]
    return bool(len(steps)) and float(np.median(steps)) * SPARSE_SAMPLES_PER_PERIOD > period


def _line_fit(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float]:
    """(slope, its standard error, residual standard deviation) of x against t."""
    if len(t) < 3:
        return math.nan, math.nan, math.nan
    result = stats.linregress(t, x)
    residual = x - (result.intercept + result.slope * t)
    residual_std = math.sqrt(float(residual @ residual) / (len(t) - 2))
    return float(result.slope), float(result.stderr), residual_std


SPARSE_SAMPLES_PER_PERIOD = 8.0
"""Below this many samples per PWM period (by the median interval), x_t / t comes from the
line-plus-periodic fit instead of the interpolated period boundaries."""
SPARSE_HARMONICS = 8
"""Harmonics of the PWM period in that fit (fewer where the window has few samples)."""


def _line_plus_periodic_fit(t: np.ndarray, x: np.ndarray, t_start: float, t_end: float,
                            period: float) -> tuple[float, float]:
    """(slope, its standard error) in m/s of x = a + V t + a motion of `period` (s), fitted
    to every sample in [t_start, t_end] by linear least squares."""
    harmonics = max(0, min(SPARSE_HARMONICS, (len(t) // 3 - 2) // 2))
    phase = 2.0 * np.pi * (t - t_start) / period
    columns = [np.ones_like(t), t - 0.5 * (t_start + t_end)]
    for k in range(1, harmonics + 1):
        columns += [np.cos(k * phase), np.sin(k * phase)]
    design = np.stack(columns, axis=1)
    coefficients, _, rank, _ = np.linalg.lstsq(design, x, rcond=None)
    residual = x - design @ coefficients
    dof = len(t) - rank
    if dof < 1:
        return float(coefficients[1]), math.nan
    covariance = float(residual @ residual) / dof * np.linalg.pinv(design.T @ design)
    return float(coefficients[1]), math.sqrt(max(float(covariance[1, 1]), 0.0))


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
    sparse = False
    if period is not None and period > 0.0:
        periods = int(math.floor((t_end - t_start) / period + 1e-9))
        if periods < 1 or t_start < time[0]:
            return None
        boundaries = t_start + period * np.arange(periods + 1)
        strobe = np.interp(boundaries, time, position)
        duration = boundaries[-1] - boundaries[0]
        slope, slope_stderr, residual_std = _line_fit(boundaries, strobe)
        window = (time >= boundaries[0]) & (time <= boundaries[-1])
        sparse = sparse_for(time[window], period)
        if sparse:
            velocity, uncertainty = _line_plus_periodic_fit(
                time[window], position[window], boundaries[0], boundaries[-1], period)
        else:
            velocity = float(strobe[-1] - strobe[0]) / duration
            uncertainty = math.sqrt(2.0) * residual_std / duration
    else:
        periods = 0
        t_window, x_window = time[inside], position[inside]
        duration = float(t_window[-1] - t_window[0])
        if duration <= 0.0:
            return None
        slope, slope_stderr, residual_std = _line_fit(t_window, x_window)
        velocity = float(x_window[-1] - x_window[0]) / duration
        uncertainty = math.sqrt(2.0) * residual_std / duration
        boundaries = t_window
    return VelocityEstimate(
        t_start=float(boundaries[0]), t_end=float(boundaries[-1]), displacement=velocity * duration,
        velocity=velocity, velocity_uncertainty=uncertainty, slope=slope, slope_stderr=slope_stderr,
        periods=periods, samples=int(np.count_nonzero(inside)), sparse=sparse)


TRACKING_GAP_FACTOR = 1.5
"""A tracking interval longer than this many median intervals is samples missing."""


@dataclasses.dataclass
class Stretch:
    """A stretch of constant command from `start` to `end` (s) and its measured velocity.

    command: the schedule in effect (None where several ran, or none); commanded: the
    velocity command (m/s; NaN in a stretch of a schedule); driving: the output drove the
    solenoid in it; ended_by: what ended it; source: the topic whose messages make it and
    sequences their numbers (first, last); damaged: why it is not measured ('' if it is);
    flags: what else the recording misses about it.
    """

    index: int
    start: float
    end: float
    command: Command | None
    estimate: VelocityEstimate | None
    commanded: float = math.nan
    driving: bool = False
    ended_by: str = ''
    source: str = ''
    sequences: tuple[int, int] | None = None
    damaged: str = ''
    flags: tuple[str, ...] = ()

    def provenance(self) -> str:
        """Where the stretch comes from: topic, numbers, times, and what it misses."""
        numbers = '' if self.sequences is None else ' ' + sequence_text(self.sequences)
        text = f'{self.source}{numbers}, {self.start:.3f}-{self.end:.3f} s'
        notes = ([f'DAMAGED: {self.damaged}'] if self.damaged else []) + list(self.flags)
        return text + (f' ({"; ".join(notes)})' if notes else '')

    def row(self) -> dict:
        """Flat table row (SI; NaN where not measured)."""
        estimate = self.estimate
        nan = math.nan
        command = self.command if self.command is not None and self.command.driving else None
        velocity = estimate.velocity if estimate else nan
        return {
            'stretch': self.index,
            'start_s': self.start,
            'end_s': self.end,
            'ended_by': self.ended_by,
            'commanded_m_s': self.commanded,
            'driving': self.driving,
            'period_s': command.period if command else nan,
            'duty': command.duty if command else nan,
            'amplitude_V': command.amplitude if command else (nan if self.driving else 0.0),
            'window_start_s': estimate.t_start if estimate else nan,
            'window_end_s': estimate.t_end if estimate else nan,
            'periods': estimate.periods if estimate else 0,
            'displacement_m': estimate.displacement if estimate else nan,
            'velocity_m_s': velocity,
            'velocity_uncertainty_m_s': estimate.velocity_uncertainty if estimate else nan,
            'slope_m_s': estimate.slope if estimate else nan,
            'slope_stderr_m_s': estimate.slope_stderr if estimate else nan,
            'error_m_s': velocity - self.commanded,
            'relative_error': (velocity - self.commanded) / self.commanded if self.commanded else nan,
            'damaged': self.damaged,
            'flags': '; '.join(self.flags),
            'source': self.source,
            'sequences': sequence_text(self.sequences) if self.sequences else '',
        }


def sequence_text(sequences: tuple[int, int]) -> str:
    first, last = sequences
    return str(first) if first == last else f'{first}-{last}'


@dataclasses.dataclass
class _Span:
    """A stretch being cut: its times, its command and what the recording says about it."""

    start: float
    end: float
    command: Command | None
    commanded: float
    ended_by: str
    source: str
    first: int
    last: int
    damaged: str = ''
    flags: list[str] = dataclasses.field(default_factory=list)


def merge_commands(commands: Sequence[Command]) -> list[Command]:
    """Consecutive schedules that are the same (e.g. re-sent) merged into the first one, unless
    schedules are missing between them (the driver's numbering): what ran then is not known."""
    merged: list[Command] = []
    for command in commands:
        if merged and merged[-1].same_command(command) and not _missing_between(merged[-1], command):
            continue
        merged.append(command)
    return merged


def _missing_between(before: Command, after: Command) -> int:
    """Schedules the driver numbered between two (0 where the numbering says nothing)."""
    from capsubot_common.topics import SUBSTITUTE_SCHEDULE_SEQUENCE
    if not (0 < before.sequence < after.sequence < SUBSTITUTE_SCHEDULE_SEQUENCE):
        return 0
    return after.sequence - before.sequence - 1


def _schedule_spans(recording: Recording, until: float) -> list[_Span]:
    """Stretches of one applied schedule that start before `until` (s)."""
    topic = recording.topics.schedule
    spans: list[_Span] = []
    previous: Command | None = None
    for command in recording.commands:
        if command.start >= until:
            break
        missing = _missing_between(previous, command) if previous is not None else 0
        if spans and not missing and spans[-1].command is not None and spans[-1].command.same_command(command):
            spans[-1].last = command.sequence
        else:
            if spans:
                spans[-1].end, spans[-1].ended_by = command.start, _ended_by(command)
                if missing:
                    numbers = sequence_text((command.sequence - missing, command.sequence - 1))
                    spans[-1].damaged = (f'schedule {numbers} missing from the recording: an unknown '
                                         f'schedule ran from some time before {command.start:.3f} s')
            spans.append(_Span(command.start, math.inf, command, math.nan, '', topic,
                               command.sequence, command.sequence))
        previous = command
    lost = recording.unlocated.get(topic, 0)
    if spans and lost:
        spans[-1].damaged = (f'{lost} schedule(s) lost that no number locates (the recorder counted '
                             'them): the last ones recorded may not be the last that ran')
    if spans and spans[-1].end == math.inf and until != math.inf:
        spans[-1].end, spans[-1].ended_by = until, 'velocity command'
    pwm_gaps = recording.gaps_of(recording.topics.pwm)
    for span in spans:
        if span.command is not None and span.command.driving:
            event = next((e for e in recording.output_events if span.start < e.time < span.end), None)
            if event is not None:
                span.end, span.ended_by = event.time, f'output off ({event.reason})'
        lost_commands = sum(g.missing for g in pwm_gaps if span.start < g.before_s and g.after_s < span.end)
        if lost_commands:
            span.flags.append(f'{lost_commands} PWM command(s) on {recording.topics.pwm} not recorded '
                              '(the schedule says what ran)')
    return spans


def _ended_by(following: Command) -> str:
    """What a schedule stretch ended with: the next command, or the output going off by itself."""
    if following.output_enabled or following.reason in ('command', 'stop'):
        return 'next schedule'
    return f'output off ({following.reason})'


def _velocity_spans(recording: Recording) -> list[_Span]:
    """Stretches of one velocity command, cut at the gaps of its stream."""
    topic = recording.velocity_topic
    gaps = sorted(recording.gaps_of(topic), key=lambda g: g.after_s)
    spans: list[_Span] = []
    previous_t = -math.inf
    for t, velocity, number in recording.velocity_commands:
        gap = next((g for g in gaps if previous_t <= g.after_s and g.before_s <= t), None)
        current = spans[-1] if spans else None
        if current is not None and gap is None and velocity == current.commanded:
            current.last = number or current.last
        else:
            if current is not None:
                if gap is not None:
                    current.end, current.ended_by = previous_t, f'command gap ({gap.text()})'
                else:
                    current.end, current.ended_by = t, 'next command'
            spans.append(_Span(t, math.inf, None, velocity, '', topic, number, number))
            if gap is not None and current is not None:
                spans[-1].flags.append(f'begins after a command gap ({gap.missing} lost)')
        previous_t = t
    return spans


def _output_changes(recording: Recording) -> list[tuple[float, bool, str]]:
    """(s, output on, reason) of every schedule and every time the driver left its active state."""
    changes = [(c.start, c.output_enabled, c.reason) for c in recording.commands]
    changes += [(e.time, False, e.reason) for e in recording.output_events]
    return sorted(changes)


def _end_at_output_off(span: _Span, changes: Sequence[tuple[float, bool, str]], final: bool) -> None:
    """End a velocity stretch where the output went off for good: for a moving command, at the
    first output-off after the last output-on of the stretch (a watchdog or fault the output
    came back from is part of the stretch; a stretch in which the output never came on keeps
    its whole length, so a command the suite did not follow shows as such); for the final
    stop command, at the output-off that closed the run (deactivate, shutdown)."""
    inside = [(t, on, reason) for t, on, reason in changes if span.start < t < span.end]
    if span.commanded != 0.0:
        last_on = max((t for t, on, _ in inside if on), default=None)
        if last_on is not None:
            off = next(((t, reason) for t, on, reason in inside if not on and t > last_on), None)
            if off is not None:
                span.end, span.ended_by = off[0], f'output off ({off[1]})'
    elif final:
        off = next(((t, reason) for t, on, reason in inside if not on and reason != 'stop'), None)
        if off is not None:
            span.end, span.ended_by = off[0], f'output off ({off[1]})'


def _schedules_in(recording: Recording, start: float, end: float) -> list[Command]:
    """The merged schedules in effect at some time in [start, end) (s)."""
    merged = merge_commands(recording.commands)
    return [c for i, c in enumerate(merged)
            if c.start < end and (i + 1 == len(merged) or merged[i + 1].start > start)]


def _mark_velocity_span(recording: Recording, span: _Span) -> None:
    """Damage from the schedules and the velocity stream; the schedule in effect."""
    schedule_topic = recording.topics.schedule
    for gap in recording.gaps_of(schedule_topic):
        if gap.after_s < span.end and span.start < gap.before_s:
            span.damaged = (f'schedule {gap.numbers()} missing from the recording (between '
                            f'{gap.after_s:.3f} and {gap.before_s:.3f} s): the output in this stretch is not known')
            break
    lost = recording.unlocated.get(recording.velocity_topic, 0)
    if lost and not span.damaged:
        span.damaged = (f'{lost} message(s) of {recording.velocity_topic} lost that no number locates '
                        '(the recorder counted them): where the command changed is not known')
    if recording.unlocated.get(schedule_topic, 0) and not span.damaged:
        last_start = max((c.start for c in recording.commands), default=math.inf)
        if span.end > last_start:
            span.damaged = (f'{recording.unlocated[schedule_topic]} schedule(s) lost that no number '
                            'locates: the output after the last one recorded is not known')


def _tracking_gap_flag(time: np.ndarray, median: float, t_start: float, t_end: float) -> str:
    inside = time[(time >= t_start) & (time <= t_end)]
    if len(inside) < 2 or not median > 0.0:
        return ''
    steps = np.diff(inside)
    long = steps[steps > TRACKING_GAP_FACTOR * median]
    missing = int(np.sum(np.round(long / median) - 1))
    return f'tracking: {missing} sample(s) missing in the window' if missing else ''


def split_stretches(recording: Recording, settle: float = 0.0) -> list[Stretch]:
    """The stretches of a recording (see the module docstring), each measured after `settle`
    seconds (>= 0); damaged ones are not measured."""
    if not settle >= 0.0:
        raise ValueError(f'settle {settle} must be >= 0 s')
    last_sample = float(recording.time[-1])
    velocity = _velocity_spans(recording) if recording.velocity_commands else []
    spans = _schedule_spans(recording, velocity[0].start if velocity else math.inf)
    changes = _output_changes(recording)
    for number, span in enumerate(velocity):
        _end_at_output_off(span, changes, final=number + 1 == len(velocity))
        _mark_velocity_span(recording, span)
    spans += velocity
    steps = np.diff(recording.time)
    median = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.0
    stretches: list[Stretch] = []
    for span in spans:
        end, ended_by = span.end, span.ended_by
        if end == math.inf:
            end, ended_by = last_sample, 'end of recording'
        elif end > last_sample:
            end = last_sample
        if end <= span.start:
            continue
        window_start = span.start + settle
        in_effect = _schedules_in(recording, window_start, end) if span.command is None else [span.command]
        command = in_effect[0] if len(in_effect) == 1 else None
        driving_periods = {round(c.period, 12) for c in in_effect if c.driving}
        driving = bool(driving_periods)
        period = next(iter(driving_periods)) if len(driving_periods) == 1 and all(
            c.driving for c in in_effect) else None
        flags = list(span.flags)
        if driving and period is None:
            flags.append('several PWM points in the window: measured over the raw samples')
        gap_flag = _tracking_gap_flag(recording.time, median, window_start, end)
        if gap_flag:
            flags.append(gap_flag)
        estimate = None if span.damaged else measure_velocity(
            recording.time, recording.housing, window_start, end, period)
        if estimate is not None and estimate.sparse and period:
            flags.append(f'sparse tracking ({period / median:.1f} samples per period): x_t / t '
                         'from a line-plus-periodic fit to every sample')
        stretches.append(Stretch(len(stretches), span.start, end, command, estimate, span.commanded,
                                 driving, ended_by, span.source, (span.first, span.last) if span.first else None,
                                 span.damaged, tuple(flags)))
    return stretches


def damaged_stretches(stretches: Sequence[Stretch]) -> list[Stretch]:
    return [s for s in stretches if s.damaged]
