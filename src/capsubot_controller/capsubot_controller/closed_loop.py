"""Closed-loop velocity: measurement from tracking, integral correction, period dither.

The map is computed with the model; the real robot differs (the paper's
Table 2: the prototype up to twice as fast as the model). The controller
measures the average housing velocity and corrects the velocity it looks up
in the map:

    target = v + Ki * integral(v - v_measured) dt

Measurement (`VelocityEstimator`): (time-weighted mean housing position over
the last whole PWM period - the same N periods earlier) / (N T), N T the
shortest whole number of periods of at least `window`. The window ends on a
period boundary of the running schedule when its phase is known. The mean over
a period is the trapezoid integral through the samples that exist, its ends
interpolated between the samples around them, divided by T: in periodic motion
x = v t + p(t), p T-periodic, the two means differ by exactly v N T, so the
oscillation inside a period cancels whatever the sample times (a camera's
jitter, dropped frames), and averaging divides the tracking noise by about
sqrt(T * tracking rate).

What a gap costs, and when a period is usable: the trapezoid replaces x over an
interval h by its chord, an error of at most h^3 |x''| / 12 in the integral.
For the oscillation's fundamental, amplitude A and omega = 2 pi / T, a gap of
h = T / 4 moves the period's mean by at most (h / T) A (omega h)^2 / 8 =
A pi^2 / 128, under 8 % of A (0.7 % of 11 mm/s for A = 0.5 mm over a 1 s
window); a gap of T / 2 by up to 62 % of A, which no longer cancels. So a
period is usable while no interval between its samples is longer than a
quarter of the period (MAX_GAP_FRACTION; or GAP_FRAMES frame intervals where
that is longer: a single lost frame at the shortest periods) and at most half
of its frames are missing (MAX_MISSING_FRACTION: every other frame lost is
still a camera at half the rate). When the last periods are not usable the
window moves back by whole periods (up to MAX_WINDOW_SHIFT); beyond that the
estimate is NaN, with the reason (reported on the controller status).

Uncertainty (`VelocityEstimate.uncertainty`, standard, m/s): the tracking
noise, estimated from each sample's residual against the chord of its
neighbours (a robust scale; the motion's own curvature inflates it, so it is
conservative), through the trapezoid weights, and the quadrature bound
sum(h^3) |x''| / 12 of both periods, |x''| the 90th percentile of the
residuals' curvature, taken as the half-width of a uniform distribution.

Actuation (`choice.VelocityChooser.blend` + `PeriodDither`): the target is
looked up on one monotone flank of V(tau) at the period where |V| is largest,
so that the velocity obtained is a continuous, monotone function of the target
(an integral correction diverges into a limit cycle otherwise: the choice
jumps between lobes of the map where a mismatched robot runs 20-40 % off in
different directions), and the two flank points around it are alternated
period by period. Alternating whole periods gives the velocity of the
weighted mean to within 1.5 % (checked with the exact model's periodic orbits
of AB, AAB, AABB... patterns at mu 0.232 and 0.348), a resolution the 1 ms
on-time grid alone does not have (neighbouring points ~1.1 mm/s apart at the
fastest period, ~10 % of half speed).

Gains (defaults Ki = 0.5 1/s, window 1 s): the window acts on the loop like a
delay of about (W + T) / 2 ~ 0.56 s and the robot settles into a new periodic
orbit within ~0.3-0.5 s, so the loop delay is D ~ 0.9 s. With a robot g times
as fast as the map, the loop is an integrator of gain Ki g with delay D:
Ki g D = 0.45 at g = 1 (phase margin ~65 deg), 0.9 at g = 2 (~40 deg), and
the error decays with the time constant 1 / (Ki g) = 2 s at g = 1. Simulated
with the exact model (capsubot_sim.simulator, the driver's core) at half and
a quarter of the fastest speed, mu x 0.5 .. 1.5, tracking noise 0 and 0.2 mm,
velocity averaged over 8 periods: within 3 % after 2-4 s for mu +-20 %, 14 s
at worst (mu x 0.5, a quarter of the speed); Ki = 0.8 or 1.2 reach faster in
easy cases but oscillate in the hard ones, a 2 s window doubles the settling
time.

Integral (`IntegralCorrection`): the error is weighted by the measurement's
certainty, 1 / (1 + (u / (UNCERTAINTY_REFERENCE |v|))^2) for an uncertainty u:
a measurement across gaps corrects less, rather than the integral freezing;
only a NaN measurement (beyond the limits above) adds nothing. Anti-windup:
the integral is clamped so that the target stays within the flank's speeds in
the commanded direction, and frozen while the command itself is beyond the
fastest point (saturated). It is reset on a change of direction and on stop.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

DEFAULT_WINDOW = 1.0         # s
#: Periods the measurement window may move back to find two usable periods.
MAX_WINDOW_SHIFT = 4
#: A period is usable with at most this share of its frames missing ...
MAX_MISSING_FRACTION = 0.5
#: ... and no interval between samples longer than this share of the period (or GAP_FRAMES
#: frame intervals, when that is longer: one lost frame is no gap at the shortest periods).
MAX_GAP_FRACTION = 0.25
GAP_FRAMES = 2.5
#: The integral weights the velocity error by 1 / (1 + (u / (this * |v|))^2), u the
#: measurement's uncertainty: an uncertainty of 3 % of the command halves the integration.
UNCERTAINTY_REFERENCE = 0.03
DEFAULT_INTEGRAL_GAIN = 0.5  # 1/s


def _check_positive(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f'{name} must be a finite number > 0 {unit}, got {value!r}')
    return float(value)


@dataclasses.dataclass(frozen=True)
class VelocityEstimate:
    """A measured average velocity (m/s) with its standard uncertainty (m/s).

    Both are NaN when the tracking samples cannot give it; `problem` then says why ('' when
    measured).
    """

    velocity: float
    uncertainty: float
    problem: str = ''

    @classmethod
    def missing(cls, problem: str) -> VelocityEstimate:
        return cls(math.nan, math.nan, problem)

    @property
    def measured(self) -> bool:
        return not self.problem


@dataclasses.dataclass(frozen=True)
class _PeriodMean:
    """The trapezoid integral of the housing position over one PWM period (m s), its noise
    variance ((m s)^2) and quadrature error bound (m s), or why the period is not usable."""

    integral: float = math.nan
    noise_variance: float = math.nan
    error_bound: float = math.nan
    problem: str = ''


class VelocityEstimator:
    """Average housing velocity (m/s) over whole PWM periods from timed positions (s, m),
    with its uncertainty; see the module docstring."""

    def __init__(self, window: float = DEFAULT_WINDOW):
        self.window = _check_positive('window', window, 's')
        self._times: collections.deque[float] = collections.deque()
        self._positions: collections.deque[float] = collections.deque()
        self._period: float | None = None
        self._phase: float | None = None
        self._valid_from = -math.inf

    def set_schedule(self, period: float, start_time: float | None = None) -> None:
        """The running PWM period (s) and, when known, the time (s) one of its periods starts."""
        self._period = _check_positive('period', period, 's')
        self._phase = None if start_time is None else float(start_time)

    def reset(self, time: float | None = None) -> None:
        """Forget every sample (before `time`, s, when given): a new motion starts."""
        self._valid_from = -math.inf if time is None else float(time)
        while self._times and (time is None or self._times[0] < time):
            self._times.popleft()
            self._positions.popleft()

    def add(self, time: float, position: float) -> None:
        """A tracking sample: time (s) and housing position (m). Out-of-order ones are dropped."""
        if not (math.isfinite(time) and math.isfinite(position)):
            return
        if time < self._valid_from or (self._times and time <= self._times[-1]):
            return
        self._times.append(float(time))
        self._positions.append(float(position))
        keep_from = time - 2.0 * (self._span() + (self._period or 0.0)) - 1.0
        while self._times and self._times[0] < keep_from:
            self._times.popleft()
            self._positions.popleft()

    def _span(self) -> float:
        """N*T (s): the shortest whole number of periods of at least `window`."""
        if self._period is None:
            return self.window
        return max(1, math.ceil(self.window / self._period - 1e-9)) * self._period

    def velocity(self, until: float | None = None) -> float:
        """The measured average velocity (m/s) from the samples up to `until` (s; all when
        None); NaN where `estimate` has none."""
        return self.estimate(until).velocity

    def estimate(self, until: float | None = None) -> VelocityEstimate:
        """The average velocity over the last whole periods of the samples up to `until`.

        (time-weighted mean position over the last whole period - the same over the period
        N periods before) / (N T); the window ends on a period boundary when the phase is
        known. When either period is not usable (module docstring: a gap longer than a
        quarter of a period, or more than half of its frames missing), the window moves
        back by whole periods, up to MAX_WINDOW_SHIFT.
        """
        if self._period is None:
            return VelocityEstimate.missing('no PWM period known yet')
        times = np.fromiter(self._times, dtype=np.float64, count=len(self._times))
        positions = np.fromiter(self._positions, dtype=np.float64, count=len(self._positions))
        if until is not None:
            keep = int(np.searchsorted(times, until, side='right'))
            times, positions = times[:keep], positions[:keep]
        if len(times) < 3:
            return VelocityEstimate.missing('fewer than 3 tracking samples since the motion began')
        period = self._period
        end = float(times[-1])
        if self._phase is not None and end >= self._phase:
            end = self._phase + math.floor((end - self._phase) / period + 1e-9) * period
        span = self._span()
        # The camera's frame interval: a low percentile of the intervals, which lost frames
        # (that lengthen some) do not move while at least a tenth of the intervals are whole.
        frame = float(np.percentile(np.diff(times), 10.0))
        noise, curvature = _noise_and_curvature(times, positions)
        problem = ''
        for shift in range(MAX_WINDOW_SHIFT + 1):
            stop = end - shift * period
            if stop - span - period < times[0]:
                return VelocityEstimate.missing(
                    problem or f'tracking covers {end - times[0]:.3f} s, less than the window '
                    f'of {span + period:.3f} s')
            first, last = (_period_mean(times, positions, edge - period, edge, frame, noise,
                                        curvature) for edge in (stop - span, stop))
            problem = first.problem or last.problem
            if not problem:
                scale = period * span
                velocity = (last.integral - first.integral) / scale
                noise_part = (first.noise_variance + last.noise_variance) / scale ** 2
                bound = (first.error_bound + last.error_bound) / scale
                # The quadrature bound as the half-width of a uniform distribution (GUM type B).
                return VelocityEstimate(float(velocity), math.sqrt(noise_part + bound ** 2 / 3.0))
        return VelocityEstimate.missing(problem + f' (also in the {MAX_WINDOW_SHIFT} windows before)')


def _noise_and_curvature(times: np.ndarray, positions: np.ndarray) -> tuple[float, float]:
    """The tracking noise (m, standard deviation) and a bound of |x''| (m/s^2) from the
    residuals of each sample against the chord of its two neighbours.

    The residual of x_i is -x'' h1 h2 / 2 for smooth motion and has variance
    noise^2 (1 + a^2 + b^2) (a, b: the chord's weights) for white noise; the robust scale
    of the normalised residuals bounds the noise (motion inflates it: conservative), their
    90th percentile |x''|.
    """
    h1 = np.diff(times)[:-1]
    h2 = np.diff(times)[1:]
    a = h2 / (h1 + h2)  # weight of x_(i-1) in the chord at t_i
    b = 1.0 - a
    residual = positions[1:-1] - (a * positions[:-2] + b * positions[2:])
    scaled = residual / np.sqrt(1.0 + a * a + b * b)
    noise = 1.4826 * float(np.median(np.abs(scaled - np.median(scaled))))
    curvature = float(np.percentile(2.0 * np.abs(residual) / (h1 * h2), 90.0))
    return noise, curvature


def _period_mean(times: np.ndarray, positions: np.ndarray, start: float, stop: float,
                 frame: float, noise: float, curvature: float) -> _PeriodMean:
    """The trapezoid integral of x over [start, stop] through the samples in it, the edges
    interpolated between the samples that straddle them."""
    before = int(np.searchsorted(times, start, side='right')) - 1  # last sample <= start
    after = int(np.searchsorted(times, stop, side='left'))         # first sample >= stop
    if before < 0 or after >= len(times):
        return _PeriodMean(problem='the period is not covered by samples at both ends')
    period = stop - start
    # Points: (start, interpolated), the samples strictly inside, (stop, interpolated); each
    # point is a weighted sum of samples, so the integral is weights . positions.
    inside = np.arange(before + 1, after)
    point_times = np.concatenate(([start], times[inside], [stop]))
    steps = np.diff(point_times)
    point_weights = np.zeros(len(point_times))
    point_weights[:-1] += steps / 2.0
    point_weights[1:] += steps / 2.0
    weights = np.zeros(after - before + 1)
    for index, (edge, low) in enumerate(((start, before), (stop, after - 1))):
        high = low + 1
        span = times[high] - times[low]
        fraction = 0.0 if span <= 0.0 else (edge - times[low]) / span
        weight = point_weights[0 if index == 0 else -1]
        weights[low - before] += weight * (1.0 - fraction)
        weights[high - before] += weight * fraction
    weights[inside - before] += point_weights[1:-1]
    samples = positions[before:after + 1]
    intervals = np.diff(times[before:after + 1])
    present = after - before - 1 + int(times[before] == start) + int(times[after] == stop)
    expected = period / frame
    if present < (1.0 - MAX_MISSING_FRACTION) * expected:
        return _PeriodMean(problem=f'{present} of ~{expected:.0f} tracking frames in a period '
                                   f'(at most {MAX_MISSING_FRACTION:.0%} may be missing)')
    longest = float(intervals.max())
    allowed = max(MAX_GAP_FRACTION * period, GAP_FRAMES * frame)
    if longest > allowed:
        return _PeriodMean(problem=f'a gap of {longest:.4f} s in the tracking (at most '
                                   f'{allowed:.4f} s: a quarter of the period or '
                                   f'{GAP_FRAMES:g} frame intervals)')
    return _PeriodMean(integral=float(weights @ samples),
                       noise_variance=noise ** 2 * float(weights @ weights),
                       error_bound=curvature * float(np.sum(intervals ** 3)) / 12.0)


def certainty_weight(uncertainty: float, commanded: float) -> float:
    """How much of a velocity error the integral takes (0..1) for a measurement with this
    standard uncertainty (m/s) of the command `commanded` (m/s): 1 when exact, 1/2 at
    UNCERTAINTY_REFERENCE of the command, 0 when the uncertainty is unknown (NaN)."""
    if not math.isfinite(uncertainty):
        return 0.0
    reference = UNCERTAINTY_REFERENCE * abs(commanded)
    if reference <= 0.0:
        return 1.0 if uncertainty <= 0.0 else 0.0
    return 1.0 / (1.0 + (uncertainty / reference) ** 2)


class IntegralCorrection:
    """target = v + Ki * integral(v - v_measured), with anti-windup; Ki in 1/s."""

    def __init__(self, gain: float = DEFAULT_INTEGRAL_GAIN):
        self.gain = _check_positive('gain', gain, '1/s')
        self.integral = 0.0  # m (integral of a velocity error over time)
        self._direction = 0

    def reset(self) -> None:
        self.integral = 0.0
        self._direction = 0

    def target(self, commanded: float, reachable: tuple[float, float]) -> float:
        """The velocity to look up in the map (m/s) for `commanded`, clamped to `reachable`.

        reachable: (slowest, fastest) |V| in m/s in the commanded direction. A
        command beyond `fastest` is returned unchanged (the map saturates it).
        """
        if commanded == 0.0:
            return 0.0
        if abs(commanded) > reachable[1]:
            return commanded
        self._clamp(commanded, reachable)
        return commanded + self.gain * self.integral

    def update(self, commanded: float, measured: float, dt: float,
               reachable: tuple[float, float], uncertainty: float = 0.0) -> float:
        """Integrate the error over dt (s), weighted by the certainty of `measured` (its
        standard uncertainty in m/s), and return the new target (m/s).

        Resets on a change of direction or a stop (commanded = 0); does not
        integrate while `measured` is NaN or the command is saturated.
        """
        direction = 0 if commanded == 0.0 else (1 if commanded > 0 else -1)
        if direction != self._direction:
            self.reset()
            self._direction = direction
        if direction == 0:
            return 0.0
        saturated = abs(commanded) > reachable[1]
        if not saturated and math.isfinite(measured) and dt > 0:
            self.integral += certainty_weight(uncertainty, commanded) * (commanded - measured) * dt
        return self.target(commanded, reachable)

    def _clamp(self, commanded: float, reachable: tuple[float, float]) -> None:
        """Keep |target| within [slowest, fastest] in the commanded direction."""
        direction = 1.0 if commanded > 0 else -1.0
        low = (reachable[0] - abs(commanded)) / self.gain
        high = (reachable[1] - abs(commanded)) / self.gain
        self.integral = direction * min(max(direction * self.integral, low), high)


class PeriodDither:
    """First-order sigma-delta over PWM periods: which of two points drives each period.

    For a share `fraction` of periods at the faster point, period after
    period, the running error between the share asked for and the share
    given stays within +-1/2 period, so the average over N periods is within
    1/(2N) of `fraction`. One decision per period index; asking again for the
    same index returns the same decision (the command is re-sent at a higher
    rate than periods pass).
    """

    def __init__(self) -> None:
        self._error = 0.0
        self._index: int | None = None
        self._faster = False

    def reset(self) -> None:
        self._error = 0.0
        self._index = None
        self._faster = False

    def faster(self, period_index: int, fraction: float) -> bool:
        """True when period `period_index` is to run at the faster point."""
        if period_index != self._index:
            self._index = period_index
            self._error += min(max(fraction, 0.0), 1.0)
            self._faster = self._error >= 0.5
            if self._faster:
                self._error -= 1.0
        return self._faster
