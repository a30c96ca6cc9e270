"""The programmable supply and the robot on its rail, as one pure class (no rclpy).

`Simulator` executes voltage schedules the way the supply's list mode does
(one period of `step`-long samples, repeated from a start time until the
next schedule) and moves the capsule with the event-driven model of
`capsubot_sim.model` driven by the output voltage: exact for the ideal
solenoid (never a fixed-step approximation), the event-located integrator
where the model has coil lag or a force gradient (the coil current then
carries over from one advance to the next).
It samples the capsule state (1 kHz by default) and the camera's marker
tracking (240 Hz by default) on fixed grids of simulated time.

Time is an integer count of nanoseconds throughout (the ROS clock's unit),
so schedule boundaries and sample grids are exact (capsubot_sim.sampling).
`capsubot_sim.pacer.Pacer` decides how far simulated time may run at a given
wall-clock time.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from capsubot_sim.model import CapsuleState, ModelParams, propagate_voltages
from capsubot_sim.model.dynamics import voltage_forces
from capsubot_sim.sampling import NS_PER_S, AdvanceResult, SampleGrid, StateSamples, TrackingSamples, seconds_to_ns

# A schedule's step must equal the supply's step to within this (ns).
STEP_TOLERANCE_NS = 1


@dataclasses.dataclass(frozen=True)
class SupplySettings:
    """The simulated supply (the voltage-to-force law is the model's, ModelParams).

    step: duration of one list sample (s); schedules must use this step.
    max_voltage: highest voltage the supply outputs (V).
    voltage_tolerance: programming resolution (V): samples in
        [-voltage_tolerance, 0) are output as 0 V and samples in
        (max_voltage, max_voltage + voltage_tolerance] as max_voltage; a
        schedule with any sample further out is rejected.
    """

    step: float = 0.001
    max_voltage: float = 20.0
    voltage_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        _require(math.isfinite(self.step) and 1e-6 <= self.step <= 10.0,
                 f'step must be in [1e-6, 10] s, got {self.step!r}')
        _require(math.isfinite(self.max_voltage) and self.max_voltage > 0.0,
                 f'max_voltage must be finite and > 0 V, got {self.max_voltage!r}')
        _require(math.isfinite(self.voltage_tolerance) and 0.0 <= self.voltage_tolerance <= 1.0,
                 f'voltage_tolerance must be in [0, 1] V, got {self.voltage_tolerance!r}')

    @property
    def step_ns(self) -> int:
        return seconds_to_ns(self.step)


@dataclasses.dataclass(frozen=True)
class TrackingSettings:
    """The camera: marker offsets and measurement noise.

    housing_marker_offset: housing marker position minus x (m).
    core_marker_offset: core marker position minus (x + xi) (m).
    noise: standard deviation of the Gaussian noise added to each marker
        position, independently per marker and frame (m); 0 = exact.
    """

    housing_marker_offset: float = 0.0
    core_marker_offset: float = 0.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        for name in ('housing_marker_offset', 'core_marker_offset'):
            value = getattr(self, name)
            _require(math.isfinite(value) and abs(value) <= 100.0,
                     f'{name} must be in [-100, 100] m, got {value!r}')
        _require(math.isfinite(self.noise) and 0.0 <= self.noise <= 1.0,
                 f'tracking noise must be in [0, 1] m, got {self.noise!r}')


@dataclasses.dataclass(frozen=True)
class ScheduleRequest:
    """A voltage schedule as the driver sends it (VoltageSchedule message).

    start_ns: when voltages[0] of the first period is output (ns, simulated
        time in simulated-time mode, wall-clock time in real-time mode).
    step: duration of each sample (s). voltages: one period (V).
    output_enabled: False means output off (no force); voltages are ignored.
    sequence: the driver's counter, reported back.
    """

    start_ns: int
    step: float
    voltages: Sequence[float]
    output_enabled: bool = True
    sequence: int = 0


@dataclasses.dataclass(frozen=True)
class Submission:
    """What the supply did with a schedule.

    accepted: False = rejected, nothing changed; `reason` says why.
    late: the start time had passed; it starts at `start_ns`, the next
        period boundary of the running schedule (at once if none runs, or if
        it turns the output off, as a supply's abort does); `reason` says so.
    superseded: sequences of pending schedules it replaced (they would have
        started at or after it).
    """

    sequence: int
    accepted: bool
    reason: str = ''
    start_ns: int | None = None
    late: bool = False
    superseded: tuple[int, ...] = ()


@dataclasses.dataclass(frozen=True)
class _Schedule:
    """An accepted schedule: output volts per sample on the supply's grid."""

    sequence: int
    start_ns: int
    step_ns: int
    voltages: np.ndarray  # output volts, one period; [0.0] when output is off
    output_enabled: bool

    @property
    def period_ns(self) -> int:
        return self.step_ns * len(self.voltages)

    def boundary_at_or_after(self, t_ns: int) -> int:
        """First period start >= t_ns (t_ns >= start_ns)."""
        periods = -((self.start_ns - t_ns) // self.period_ns)  # ceil
        return self.start_ns + max(periods, 0) * self.period_ns

    def voltage_at(self, t_ns: int) -> float:
        index = ((t_ns - self.start_ns) // self.step_ns) % len(self.voltages)
        return float(self.voltages[index])


class Simulator:
    """Supply + capsule robot: schedules in, sampled state and tracking out.

    params: the model (Table 1 by default). initial_state: where the robot
    starts and returns to on reset(). start_ns: the simulated time at
    construction. seed: seeds the tracking noise generator
    (numpy.random.Generator); the same seed and inputs give the same output.
    """

    def __init__(self, params: ModelParams | None = None,
                 initial_state: CapsuleState | None = None, *,
                 supply: SupplySettings | None = None,
                 tracking: TrackingSettings | None = None,
                 state_rate: float = 1000.0, tracking_rate: float = 240.0,
                 seed: int | None = None, start_ns: int = 0):
        self.params = params or ModelParams()
        self.initial_state = initial_state or CapsuleState()
        self.supply = supply or SupplySettings()
        self.tracking = tracking or TrackingSettings()
        self._state = self.initial_state
        self._time_ns = int(start_ns)
        self._active: _Schedule | None = None
        self._pending: list[_Schedule] = []
        self._state_grid = SampleGrid(state_rate, self._time_ns)
        self._tracking_grid = SampleGrid(tracking_rate, self._time_ns)
        self._rng = np.random.default_rng(seed)
        self._advanced = False  # advance() ran (join_clock is no longer possible)

    # --- read-only views -------------------------------------------------
    @property
    def time_ns(self) -> int:
        """Simulated time reached (ns)."""
        return self._time_ns

    @property
    def state(self) -> CapsuleState:
        """Capsule state at time_ns."""
        return self._state

    @property
    def active_sequence(self) -> int | None:
        """Sequence of the running schedule (None before the first)."""
        return None if self._active is None else self._active.sequence

    @property
    def pending(self) -> tuple[tuple[int, int], ...]:
        """(sequence, start_ns) of accepted schedules not yet started."""
        return tuple((s.sequence, s.start_ns) for s in self._pending)

    @property
    def output_enabled(self) -> bool:
        return self._active is not None and self._active.output_enabled

    @property
    def running_period_ns(self) -> int | None:
        """Period of the running schedule (ns), None when the output is off."""
        active = self._active
        return active.period_ns if active is not None and active.output_enabled else None

    @property
    def next_sample_ns(self) -> int:
        """Earliest state or tracking instant not yet returned (ns)."""
        return min(self._state_grid.next_time, self._tracking_grid.next_time)

    @property
    def state_rate(self) -> float:
        return self._state_grid.rate

    @property
    def tracking_rate(self) -> float:
        return self._tracking_grid.rate

    def voltage_at(self, t_ns: int) -> float:
        """Output voltage (V) at t_ns >= time_ns per the accepted schedules."""
        schedule = self._active
        for pending in self._pending:
            if pending.start_ns <= t_ns:
                schedule = pending
        if schedule is None or not schedule.output_enabled:
            return 0.0
        return schedule.voltage_at(t_ns)

    # --- inputs ----------------------------------------------------------
    def submit(self, request: ScheduleRequest) -> Submission:
        """Validate and queue a schedule; a rejection changes nothing."""
        sequence = int(request.sequence)
        if request.output_enabled:
            problem = self._validate(request)
            if problem:
                return Submission(sequence, accepted=False, reason=problem)
            supply = self.supply
            voltages = np.clip(np.asarray(request.voltages, dtype=float), 0.0, supply.max_voltage)
            step_ns = supply.step_ns
        else:
            voltages = np.zeros(1)
            step_ns = self.supply.step_ns
        start_ns = int(request.start_ns)
        late = start_ns < self._time_ns
        reason = ''
        if late:
            running = self._active
            if not request.output_enabled:
                start_ns = self._time_ns
                where = 'now (output off takes effect at once, as on a supply)'
            elif running is not None and running.output_enabled:
                start_ns = running.boundary_at_or_after(self._time_ns)
                where = 'the next period boundary of the running schedule'
            else:
                start_ns = self._time_ns
                where = 'now (no schedule running)'
            reason = (f'start time {request.start_ns / NS_PER_S:.9f} s is '
                      f'{(self._time_ns - request.start_ns) / NS_PER_S:.6f} s in the past; '
                      f'started at {start_ns / NS_PER_S:.9f} s, {where}')
        superseded = tuple(s.sequence for s in self._pending if s.start_ns >= start_ns)
        self._pending = [s for s in self._pending if s.start_ns < start_ns]
        self._pending.append(_Schedule(sequence, start_ns, step_ns, voltages,
                                       bool(request.output_enabled)))
        return Submission(sequence, accepted=True, reason=reason, start_ns=start_ns,
                          late=late, superseded=superseded)

    def _validate(self, request: ScheduleRequest) -> str:
        supply = self.supply
        step = request.step
        if not (isinstance(step, (int, float)) and math.isfinite(step)
                and abs(step * NS_PER_S - supply.step_ns) <= STEP_TOLERANCE_NS):
            return (f'step {step!r} s must equal the supply step {supply.step!r} s '
                    f'(within {STEP_TOLERANCE_NS} ns)')
        voltages = np.asarray(request.voltages, dtype=float)
        if voltages.ndim != 1 or voltages.size == 0:
            return 'voltages is empty: an enabled schedule needs at least one sample'
        bad = np.flatnonzero(~np.isfinite(voltages))
        if bad.size:
            return f'voltages[{bad[0]}] = {float(voltages[bad[0]])!r} is not finite'
        low, high = -supply.voltage_tolerance, supply.max_voltage + supply.voltage_tolerance
        bad = np.flatnonzero((voltages < low) | (voltages > high))
        if bad.size:
            return (f'voltages[{bad[0]}] = {float(voltages[bad[0]])!r} V is outside the supply range '
                    f'0..{supply.max_voltage:g} V (tolerance {supply.voltage_tolerance:g} V)')
        return ''

    def set_params(self, params: ModelParams) -> None:
        """Change the model (an environment change); applies from the next advance."""
        if not isinstance(params, ModelParams):
            raise TypeError(f'params must be ModelParams, got {type(params).__name__}')
        self.params = params

    def set_supply(self, supply: SupplySettings) -> None:
        """Change the supply; the step may not change (schedules are on its grid).

        max_voltage and voltage_tolerance apply to schedules submitted afterwards.
        """
        if supply.step_ns != self.supply.step_ns:
            raise ValueError(f'step cannot change while running (is {self.supply.step!r} s)')
        self.supply = supply

    def set_tracking(self, tracking: TrackingSettings) -> None:
        """Change the camera model; applies from the next frame."""
        self.tracking = tracking

    def set_initial_state(self, state: CapsuleState) -> None:
        """Where reset() puts the robot."""
        self.initial_state = state

    def reset(self) -> None:
        """Put the robot back at its initial state; time, schedules and noise run on."""
        self._state = self.initial_state

    def join_clock(self, t_ns: int) -> None:
        """Move the start of a simulation that has not run yet to `t_ns` (a simulator that
        follows another's clock starts where that clock is, not at 0). ValueError once it
        has advanced or has a schedule."""
        if self._active is not None or self._pending or self._advanced:
            raise ValueError('join_clock: the simulation has already run or has a schedule')
        self._time_ns = int(t_ns)
        self._state_grid = SampleGrid(self._state_grid.rate, self._time_ns)
        self._tracking_grid = SampleGrid(self._tracking_grid.rate, self._time_ns)

    # --- time ------------------------------------------------------------
    def boundary_after(self, periods: int = 1) -> int:
        """The `periods`-th period boundary after time_ns (ns).

        Boundaries are those of the schedule running at each instant, plus
        the start of every pending schedule; with the output off a period
        is one supply step.
        """
        if periods < 1:
            raise ValueError(f'periods must be >= 1, got {periods}')
        t = self._time_ns
        for _ in range(periods):
            t = self._next_boundary(t)
        return t

    def _next_boundary(self, t_ns: int) -> int:
        schedule = self._active
        next_start = None
        for pending in self._pending:
            if pending.start_ns <= t_ns:
                schedule = pending
            elif next_start is None:
                next_start = pending.start_ns
        if schedule is None or not schedule.output_enabled:
            base, period = (schedule.start_ns if schedule else 0), self.supply.step_ns
        else:
            base, period = schedule.start_ns, schedule.period_ns
        boundary = base + ((t_ns - base) // period + 1) * period
        return boundary if next_start is None else min(boundary, next_start)

    def advance(self, to_ns: int) -> AdvanceResult:
        """Integrate exactly up to to_ns (ns) and return the samples due in (time_ns, to_ns].

        The state continues across schedule changes; each schedule applies
        from its start. Samples at to_ns are included; an advance by zero
        returns nothing (its samples come with the next advance).
        """
        to_ns = int(to_ns)
        from_ns = self._time_ns
        if to_ns < from_ns:
            raise ValueError(f'cannot advance to {to_ns} ns: simulated time is already {from_ns} ns')
        if to_ns == from_ns:
            return self._empty_result()
        self._advanced = True
        edges, volts, activated = self._segments(from_ns, to_ns)
        state_times = self._state_grid.take_until(to_ns)
        tracking_times = self._tracking_grid.take_until(to_ns)
        n_state = len(state_times)
        times = np.concatenate((state_times, tracking_times))
        order = np.argsort(times, kind='stable')  # both sorted: a merge; duplicates are fine
        sorted_times = times[order]

        params = self.params
        # Offsets from the same float conversion as the segment edges, so the
        # last sample lies exactly at the end of the last segment.
        durations = np.diff((edges - from_ns) * 1e-9)
        self._state, samples = propagate_voltages(
            params, self._state, volts, durations,
            sample_times=(sorted_times - from_ns) * 1e-9 if len(times) else None)
        self._time_ns = to_ns
        if not len(times):
            return self._empty_result(activated)
        assert samples is not None  # propagate_voltages samples whenever it is given sample times

        row = np.empty_like(order)
        row[order] = np.arange(len(order))
        piece = np.minimum(np.searchsorted(edges, times, side='right') - 1, len(volts) - 1)
        voltage = volts[piece]
        # The voltage is right-continuous: a sample at to_ns shows the step starting there.
        voltage[times == to_ns] = self.voltage_at(to_ns)
        state_rows, tracking_rows = row[:n_state], row[n_state:]
        if params.closed_form:
            # The force follows the voltage at once: right-continuous like it.
            force = voltage_forces(params, voltage[:n_state])
        else:
            force = samples.force[state_rows]
        states = StateSamples(
            time_ns=state_times, x=samples.x[state_rows], x_dot=samples.x_dot[state_rows],
            xi=samples.xi[state_rows], xi_dot=samples.xi_dot[state_rows],
            force=force, friction=samples.friction[state_rows],
            voltage=voltage[:n_state], stuck=samples.stuck[state_rows])
        tracking = self._track(tracking_times, samples.x[tracking_rows], samples.xi[tracking_rows])
        return AdvanceResult(states, tracking, activated)

    def _track(self, times: np.ndarray, x: np.ndarray, xi: np.ndarray) -> TrackingSamples:
        camera = self.tracking
        housing = x + camera.housing_marker_offset
        core = x + xi + camera.core_marker_offset
        if camera.noise > 0.0 and len(times):
            noise = self._rng.normal(0.0, camera.noise, size=(len(times), 2))
            housing = housing + noise[:, 0]
            core = core + noise[:, 1]
        return TrackingSamples(times, housing, core)

    def _segments(self, from_ns: int, to_ns: int):
        """Piecewise-constant output voltage on [from_ns, to_ns]: edges (int64 ns), volts, activated.

        Starts pending schedules whose start is <= to_ns; runs of equal
        voltage are merged so the model sees as few pieces as possible.
        """
        edge_parts: list[np.ndarray] = []
        volt_parts: list[np.ndarray] = []
        activated: list[int] = []
        t = from_ns
        while True:
            upcoming = self._pending[0] if self._pending and self._pending[0].start_ns <= to_ns else None
            end = upcoming.start_ns if upcoming else to_ns
            if end > t:
                e, v = self._epoch(self._active, t, end)
                edge_parts.append(e)
                volt_parts.append(v)
                t = end
            if upcoming is None:
                break
            self._active = self._pending.pop(0)
            activated.append(self._active.sequence)
        starts = np.concatenate(edge_parts)
        volts = np.concatenate(volt_parts)
        keep = np.empty(len(volts), dtype=bool)
        keep[0] = True
        np.not_equal(volts[1:], volts[:-1], out=keep[1:])
        edges = np.append(starts[keep], np.int64(to_ns))
        return edges, volts[keep], tuple(activated)

    @staticmethod
    def _epoch(schedule: _Schedule | None, begin: int, end: int):
        """Piece starts (ns) and volts of one schedule over [begin, end)."""
        if schedule is None or not schedule.output_enabled:
            return np.array([begin], dtype=np.int64), np.zeros(1)
        step = schedule.step_ns
        first = (begin - schedule.start_ns) // step
        last = -((schedule.start_ns - end) // step)  # ceil: one past the last step touched
        indices = np.arange(first, last, dtype=np.int64)
        starts = schedule.start_ns + indices * step
        starts[0] = begin
        return starts, schedule.voltages[indices % len(schedule.voltages)]

    def _empty_result(self, activated: tuple[int, ...] = ()) -> AdvanceResult:
        empty_i = np.zeros(0, dtype=np.int64)
        empty_f = np.zeros(0)
        states = StateSamples(empty_i, empty_f, empty_f, empty_f, empty_f, empty_f,
                              empty_f, empty_f, np.zeros(0, dtype=bool))
        return AdvanceResult(states, TrackingSamples(empty_i, empty_f, empty_f), activated)


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)
