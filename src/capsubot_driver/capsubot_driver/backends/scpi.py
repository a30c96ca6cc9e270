"""ScpiBackend: a programmable supply over SCPI runs each schedule as a list, driven from a worker
thread of its own (no rclpy); see the package docstring for the faults it counts, and
supervision.py for the supervision deadline."""
from __future__ import annotations

import math
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import replace

from ..core import ScheduleEvent
from ..schedule import PwmSchedule
from ..scpi.instrument_profiles import InstrumentError, SupplyProfile, SupplySetup
from ..scpi.transport import ConnectionFault
from .base import BackendStatus, OutputBackend
from .list_timing import (
    LATENESS_TOLERANCE_NS,
    READBACK_GUARD_NS,
    change_times,
    late_start,
    rearm_boundary_ns,
    shared_list_count,
)
from .supervision import DEFAULT_SUPERVISION_DEADLINE, Supervision, SupervisionLapse

# After a link fault with the output state unknown, the worker stays silent
# for the instrument's watchdog delay plus this, so the supply turns its
# output off by itself before any reconnection attempt can feed the watchdog.
WATCHDOG_QUIET_MARGIN_S = 0.5


class ScpiBackend(OutputBackend):
    """A supply over SCPI, driven from a worker thread.

    Link faults (ConnectionFault) drop the pending schedule and are followed
    at once by a best-effort output off on a fresh connection
    (profile.emergency_off). When that does not confirm the output off, the
    worker stays silent for the instrument's watchdog delay plus a margin, so
    the supply's own watchdog turns the output off, and only then reconnects;
    reconnection attempts back off exponentially (`reconnect_initial`
    doubling up to `reconnect_max`, seconds) and every (re)connection first
    forces the output off (profile.connect_safe). Instrument errors turn the
    output off; read-backs that show the output off (or on) without the
    driver asking are 'protection' faults. Times of events are wall-clock
    nanoseconds (`clock_ns`, the ROS clock without simulated time).
    """

    name = 'scpi'

    def __init__(self, transport, profile: SupplyProfile, setup: SupplySetup, *,
                 readback_period: float, reconnect_initial: float = 0.2,
                 reconnect_max: float = 5.0,
                 supervision_deadline: float = DEFAULT_SUPERVISION_DEADLINE,
                 clock_ns: Callable[[], int] = time.time_ns,
                 log: Callable[[str], None] | None = None,
                 warn: Callable[[str], None] | None = None):
        if not readback_period > 0.0:
            raise ValueError(f'readback period must be > 0 s, got {readback_period!r}')
        if not 0.0 < reconnect_initial <= reconnect_max:
            raise ValueError(f'reconnect back-off must satisfy 0 < initial ({reconnect_initial!r} s)'
                             f' <= max ({reconnect_max!r} s)')
        self.supervision = Supervision(supervision_deadline, readback_period)
        self.transport = transport
        self.profile = profile
        self.setup = setup
        self.readback_period_ns = round(readback_period * 1e9)
        self.reconnect_initial = reconnect_initial
        self.reconnect_max = reconnect_max
        self.clock_ns = clock_ns
        self.log = log or (lambda message: None)
        self.warn = warn or self.log
        resource = getattr(getattr(transport, 'settings', None), 'resource', '')
        self._status = BackendStatus(backend=self.name, resource=resource)
        self._status_lock = threading.Lock()
        self._cond = threading.Condition()
        self._desired: ScheduleEvent | None = None
        self._limits_pending: tuple[float, float] | None = None
        self._closing = False
        self._off_confirmed = False
        self._thread: threading.Thread | None = None
        # Worker-thread state.
        self._connected = False
        self._applied: ScheduleEvent | None = None
        self._running: PwmSchedule | None = None
        self._output_on = False      # what the driver last commanded
        self._possibly_on = False    # conservative: a load or the list may have the output on
        self._phase_offset_ns = 0
        self._rearm_at_ns: int | None = None  # shared instrument: next re-arm boundary
        self._backoff = reconnect_initial
        self._backoff_used = reconnect_initial
        self._next_attempt_mono = 0
        self._next_readback_ns = 0

    # -- interface -------------------------------------------------------
    def start(self) -> None:
        """Connect in the caller's thread (raises ConnectionFault or InstrumentError), then
        start the worker."""
        self._update(reconnect_attempts=1)
        try:
            self.transport.open()
            identity = self.profile.connect_safe(self.setup)
        except (ConnectionFault, InstrumentError):
            self.transport.close()
            self._update(connected=False)
            raise
        self._connected_as(identity)
        self._thread = threading.Thread(target=self._run, name='scpi-backend', daemon=True)
        self._thread.start()

    def check(self, pwm: PwmSchedule) -> str:
        return self.profile.check_pwm(pwm)

    def apply(self, event: ScheduleEvent) -> None:
        with self._cond:
            self._desired = event
            self._cond.notify_all()

    def set_limits(self, max_voltage: float, max_current: float) -> None:
        with self._cond:
            self.setup = replace(self.setup, max_voltage=max_voltage, max_current=max_current)
            self._limits_pending = (max_voltage, max_current)
            self._cond.notify_all()

    def status(self) -> BackendStatus:
        with self._status_lock:
            status = self._status
        return self.supervision.stale(status, time.monotonic_ns())

    def close(self, timeout: float) -> bool:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is None:
            return self._off_confirmed
        self._thread.join(timeout)
        if self._thread.is_alive():
            return False
        return self._off_confirmed

    # -- worker ----------------------------------------------------------
    def _update(self, **changes) -> None:
        with self._status_lock:
            self._status = replace(self._status, **changes)

    def _run(self) -> None:
        while True:
            with self._cond:
                if self._closing:
                    break
            try:
                self._step()
            except ConnectionFault as error:
                self._connection_lost(str(error))
            except InstrumentError as error:
                self._instrument_error(error)
            except Exception as error:
                self.log(f'unexpected error in the SCPI worker: {traceback.format_exc()}')
                self._connection_lost(f'unexpected {type(error).__name__}: {error}')
        self._final_off()

    def _step(self) -> None:
        if not self._connected:
            self._try_connect()
            return
        try:
            self._service()
        except SupervisionLapse as lapse:
            self._lapsed(lapse.age_s)

    def _ask(self, operation: Callable, *args):
        """Run a profile operation that ends in a reply; while the output may be on, its
        replies must come by the supervision deadline. An answered one confirms the link
        from the time it was sent."""
        sent_ns = time.monotonic_ns()
        self.transport.reply_deadline_ns = self.supervision.reply_deadline_ns(self._possibly_on)
        result = operation(*args)
        self.supervision.confirm(sent_ns)
        self._supervise()
        return result

    def _supervise(self) -> None:
        """Publish until when the output state is known (None: the output is off)."""
        self._update(supervised_until_ns=self.supervision.reply_deadline_ns(self._possibly_on))

    def _lapsed(self, age_s: float) -> None:
        """Supervision lapsed while the output may have been on: read back what it does, then
        turn it off and report both (a link fault on the way is handled as one)."""
        self.transport.reply_deadline_ns = None
        self.supervision.confirm(time.monotonic_ns())
        readback = self.profile.read_back()
        self.profile.stop()
        reason = self.supervision.lapse_reason(age_s, readback.output_disabled, self._output_on)
        self.warn(reason)
        self._record_fault(reason, 'supervision', measured_voltage=readback.voltage,
                           measured_current=readback.current, output_known=True,
                           output_note='off (turned off after the lapse)',
                           **self._stopped_by_worker())

    def _stopped_by_worker(self) -> dict:
        """The worker turned the output off by itself (a fault): a pending schedule that turns
        it on is dropped (it never resumes by itself), a pending off is done. Returns the
        status changes, for the fault's update (one update: the node never sees half)."""
        with self._cond:
            pending = self._desired
            if pending is not None and pending.pwm is not None:
                self._desired = pending = None
        self._applied = pending
        self._running = None
        self._output_on = False
        self._possibly_on = False
        return {'supervised_until_ns': None,
                **({'applied_sequence': pending.sequence} if pending is not None else {})}

    def _sleep_until_mono(self, target_ns: int) -> bool:
        """Wait (interruptibly by close) until monotonic `target_ns`; False when closing."""
        while True:
            with self._cond:
                if self._closing:
                    return False
                remaining = target_ns - time.monotonic_ns()
                if remaining <= 0:
                    return True
                self._cond.wait(remaining / 1e9)

    def _try_connect(self) -> None:
        if not self._sleep_until_mono(self._next_attempt_mono):
            return
        attempts = self.status().reconnect_attempts + 1
        self._update(reconnect_attempts=attempts)
        try:
            self.transport.open()
            identity = self.profile.connect_safe(self.setup)
        except (ConnectionFault, InstrumentError) as error:
            self.transport.close()
            self._schedule_reconnect()
            self._update(connected=False, fault=f'cannot connect: {error}', identity='')
            self.log(f'connect to {self.status().resource} failed ({error}); '
                     f'next try in {self._backoff_used:.2f} s')
            return
        self._connected_as(identity)
        self.log(f'connected to {identity} (output forced off)')

    def _connected_as(self, identity: str) -> None:
        self._connected = True
        self._output_on = False
        self._possibly_on = False
        self._running = None
        self._phase_offset_ns = 0
        self._backoff = self.reconnect_initial
        with self._cond:
            desired = self._desired
            if desired is not None and desired.pwm is not None:
                self._desired = None  # a schedule from before the fault never resumes by itself
            self._applied = self._desired
            self._limits_pending = None  # connect_safe programmed the current limits
        self._next_readback_ns = 0
        self.supervision.confirm(time.monotonic_ns())  # connect_safe was answered just now
        self._update(connected=True, identity=identity, fault='', output_enabled=False,
                     running=False, reconnect_attempts=0, output_known=True,
                     output_note='off (forced off on connection)', supervised_until_ns=None)

    def _schedule_reconnect(self) -> None:
        self._backoff_used = self._backoff
        self._next_attempt_mono = time.monotonic_ns() + round(self._backoff * 1e9)
        self._backoff = min(2.0 * self._backoff, self.reconnect_max)

    def _connection_lost(self, reason: str) -> None:
        """Output off on a fresh connection if possible, else let the instrument's watchdog expire."""
        self.transport.close()
        self.transport.reply_deadline_ns = None
        self._connected = False
        self._running = None
        self._output_on = False
        with self._cond:
            self._desired = None
            self._applied = None
        status = self.status()
        self._update(connected=False, output_enabled=False, running=False, fault=reason,
                     last_fault=reason, fault_kind='link', fault_count=status.fault_count + 1,
                     measured_voltage=math.nan, measured_current=math.nan,
                     supervised_until_ns=None)
        self.log(f'connection fault: {reason}')
        if self._possibly_on and not self._best_effort_off():
            delay = self.setup.watchdog_delay
            if delay > 0:
                quiet = delay + WATCHDOG_QUIET_MARGIN_S
                last_io = self.transport.last_io_ns or time.monotonic_ns()
                self._next_attempt_mono = last_io + round(quiet * 1e9)
                self._backoff = self.reconnect_initial
                note = (f'unknown: no I/O for {quiet:.1f} s so that the supply\'s own watchdog '
                        f'({delay:g} s) turns it off, then reconnecting' if not
                        self.setup.shared_instrument else
                        f'unknown: reconnecting in {quiet:.1f} s, when the channel\'s finite list '
                        f'(at most {delay:g} s) has run out to 0 V (the shared instrument\'s '
                        'watchdog is fed by the other drivers)')
                self._update(output_known=False, output_note=note)
                self.warn(f'output state {note}')
                self._possibly_on = False  # after the quiet time the watchdog has latched it off
                return
            self._update(output_known=False, output_note='unknown (instrument watchdog not armed)')
            self.warn('output state unknown and the instrument watchdog is not armed '
                      '(unsafe_disable_instrument_watchdog): check the supply')
        self._schedule_reconnect()
        self.log(f'reconnecting in {self._backoff_used:.2f} s')

    def _best_effort_off(self) -> bool:
        """Off commands on a fresh session; True when the instrument confirmed the output off."""
        try:
            self.transport.open()
            confirmed = self.profile.emergency_off()
        except (ConnectionFault, InstrumentError) as error:
            self.log(f'best-effort output off failed: {error}')
            confirmed = False
        finally:
            self.transport.close()
        if confirmed:
            self._possibly_on = False
            self._update(output_known=True, output_note='off (confirmed on a fresh connection)')
            self.log('output off confirmed on a fresh connection')
        return confirmed

    def _instrument_error(self, error: InstrumentError) -> None:
        reason = str(error)
        self.log(f'{reason}; turning the output off')
        try:
            self._ask(self.profile.stop)
        except ConnectionFault as fault:
            self._record_fault(reason, 'instrument', count_error=True)
            self._connection_lost(str(fault))
            return
        except InstrumentError as stop_error:
            self.log(f'{stop_error} (while turning the output off)')
            with self._cond:
                self._desired = None
            self._running = None
            self._applied = None
            self._output_on = False
            self._record_fault(reason, 'instrument', count_error=True)
            return
        self._record_fault(reason, 'instrument', count_error=True, **self._stopped_by_worker())

    def _record_fault(self, reason: str, kind: str, count_error: bool = False, **changes) -> None:
        status = self.status()
        errors = status.instrument_errors + ((reason,) if kind == 'instrument' else ())
        self._update(output_enabled=False, running=False, fault=reason, last_fault=reason,
                     fault_kind=kind, fault_count=status.fault_count + 1,
                     consecutive_errors=status.consecutive_errors + (1 if count_error else 0),
                     instrument_errors=errors[-10:], **changes)

    def _service(self) -> None:
        self.supervision.check(time.monotonic_ns(), self._possibly_on)
        with self._cond:
            desired = self._desired
            limits, self._limits_pending = self._limits_pending, None
        if desired is not None and desired is not self._applied:
            if desired.pwm is None:
                self._ask(self.profile.stop)
                self._running = None
                self._output_on = False
                self._possibly_on = False
                self._applied = desired
                self._supervise()
                self._update(output_enabled=False, running=False,
                             applied_sequence=desired.sequence)
            else:
                self._change(desired, desired.pwm)
            if limits is not None:
                with self._cond:
                    self._limits_pending = self._limits_pending or limits
            return
        if limits is not None:
            self._ask(self.profile.set_limits, limits[0], limits[1], self.setup.ovp_margin)
            self.log(f'limits programmed: CURR {limits[1]:g} A, VOLT:PROT '
                     f'{limits[0] + self.setup.ovp_margin:g} V')
            return
        now = self.clock_ns()
        rearm = self._rearm_check_ns()
        if desired is not None and rearm is not None and self._rearm_at_ns is not None and now >= rearm:
            # The same PWM again from the re-arm boundary on (see the profiles' docstring):
            # loaded in the last off-time and triggered on the boundary, as a change is.
            with self._cond:
                if self._desired is desired:
                    self._desired = replace(desired, start_ns=self._rearm_at_ns)
            return
        if now >= self._next_readback_ns:
            self._read_back()
            now = self.clock_ns()
        wake = self._next_readback_ns if rearm is None else min(self._next_readback_ns, rearm)
        with self._cond:
            if self._desired is desired and not self._closing and self._limits_pending is None:
                self._cond.wait(max(0, wake - now) / 1e9)

    def _rearm_check_ns(self) -> int | None:
        """When to set up the next re-arm of a finite list (a period before its boundary)."""
        if self._running is None or self._rearm_at_ns is None:
            return None
        return self._rearm_at_ns - self._running.period_ns

    def _read_back(self) -> None:
        readback = self._ask(self.profile.read_back)
        self._next_readback_ns = self.clock_ns() + self.supervision.ask_in_ns(
            time.monotonic_ns(), self.readback_period_ns, self._possibly_on)
        self._update(measured_voltage=readback.voltage, measured_current=readback.current,
                     current_limited=readback.current_limited,
                     running=readback.list_running and not readback.output_disabled
                     and self._output_on,
                     output_enabled=self._output_on and not readback.output_disabled)
        if self._output_on == (not readback.output_disabled):
            return
        reason = ('the supply turned its output off by itself (protection: over-voltage, '
                  'over-current, watchdog or front panel)' if self._output_on else
                  'the supply output is on although the driver commanded it off')
        self.warn(f'{reason}; turning the output off')
        self._ask(self.profile.stop)
        self._record_fault(reason, 'protection', **self._stopped_by_worker())

    def _wait_until(self, target_ns: int, event: ScheduleEvent) -> bool:
        """Sleep until `target_ns`, reading back when due; False when superseded or closing."""
        while True:
            with self._cond:
                if self._closing or self._desired is not event:
                    return False
            self.supervision.check(time.monotonic_ns(), self._possibly_on)
            now = self.clock_ns()
            remaining = target_ns - now
            if remaining <= 0:
                return True
            if now >= self._next_readback_ns and remaining > READBACK_GUARD_NS:
                self._read_back()
                continue
            wake = remaining
            if remaining > READBACK_GUARD_NS:
                wake = min(remaining - READBACK_GUARD_NS, max(0, self._next_readback_ns - now))
            with self._cond:
                if self._desired is event and not self._closing:
                    self._cond.wait(max(wake, 0) / 1e9)

    def _change(self, event: ScheduleEvent, pwm: PwmSchedule) -> None:
        """Abort during the running list's last off-time, load, trigger on the boundary
        (list_timing.change_times); a late trigger shifts the phase only until the next
        change. `pwm`: the event's (not None)."""
        received_ns = self.clock_ns()
        running = self._running
        prepare_at, trigger_at = change_times(event.start_ns, running, self._phase_offset_ns,
                                              received_ns)
        if not self._wait_until(prepare_at, event):
            return
        self._possibly_on = True
        count = (shared_list_count(pwm, self.setup.watchdog_delay)
                 if self.setup.shared_instrument else None)
        self._ask(self.profile.load, pwm, self._output_on, count)
        loaded_ns = self.clock_ns()
        self._running = None
        self._rearm_at_ns = None
        self._output_on = True
        self._update(output_enabled=True, running=False)
        if not self._wait_until(trigger_at, event):
            return
        sent_ns = self.clock_ns()
        self._ask(self.profile.trigger)
        lateness = sent_ns - event.start_ns
        self._phase_offset_ns = lateness if lateness > LATENESS_TOLERANCE_NS else 0
        self._running = pwm
        self._applied = event
        if count is not None:
            self._rearm_at_ns = rearm_boundary_ns(event.start_ns, pwm, count)
        status = self.status()
        cause = late_start(event.start_ns, received_ns, loaded_ns, sent_ns, pwm.step_ns,
                           change=running is not None)
        self._update(running=True, applied_sequence=event.sequence, trigger_lateness=lateness / 1e9,
                     late_schedules=status.late_schedules + (1 if cause else 0),
                     late_cause=cause or status.late_cause, consecutive_errors=0, fault='')
        self._next_readback_ns = max(self._next_readback_ns, self.clock_ns() + READBACK_GUARD_NS)

    def _final_off(self) -> None:
        """Output off (on a fresh session if the link is down); disarm the watchdog once off."""
        self.transport.reply_deadline_ns = None  # the last off waits its full visa_timeout
        try:
            if not self._connected:
                self.transport.open()
                if not self.profile.emergency_off():
                    raise ConnectionFault('the supply did not confirm its output off')
            else:
                self.profile.stop()
            self._off_confirmed = True
            if not self.setup.shared_instrument:  # global: the other drivers' channels need it
                self.profile.disarm_watchdog()
        except (ConnectionFault, InstrumentError) as error:
            if self._off_confirmed:
                self.log(f'output off, but the I/O watchdog could not be disarmed: {error}')
            else:
                self.log(f'could not confirm the output off on close: {error}')
        finally:
            self.transport.close()
            self._connected = False
            self._update(connected=False, output_enabled=False, running=False,
                         supervised_until_ns=None, output_known=self._off_confirmed,
                         output_note='off (confirmed on close)' if self._off_confirmed else
                         'unknown: not confirmed on close')
