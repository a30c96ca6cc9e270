"""Fakes of the SCPI backend's transport and instrument profile, for the driver's unit tests."""
import threading
import time

from capsubot_driver.backends import ScpiBackend
from capsubot_driver.scpi.instrument_profiles import InstrumentError, Readback, SupplySetup
from capsubot_driver.scpi.transport import ConnectionFault


class FakeTransport:
    def __init__(self):
        self.opened = 0
        self.refuse = False
        self.last_io_ns = 0
        self.opens: list[int] = []
        self.reply_deadline_ns = None  # set by the backend, honoured by FakeProfile's replies

    def open(self):
        self.opens.append(time.monotonic_ns())
        if self.refuse:
            raise ConnectionFault('refused')
        self.opened += 1
        self.last_io_ns = time.monotonic_ns()

    def close(self):
        pass


class FakeProfile:
    """Logs (wall ns, action) and can fail the next read-back. Every operation that ends in a
    reply takes `reply_delay` s and, like VisaTransport, fails when its reply would come after
    the transport's reply deadline."""

    def __init__(self, transport: FakeTransport | None = None):
        self.transport = transport
        self.reply_delay = 0.0
        self.read_back_hook = None  # called during a read-back (in the worker thread)
        self.log: list[tuple[int, str, object]] = []
        self.fail_next_readback = False
        self.readback_disabled = False
        self.confirm_off = True
        self.load_error: str = ''
        self.connect_error: Exception | None = None
        self.output = False  # what the fake supply's output does
        self.lock = threading.Lock()

    def _record(self, action, detail=None):
        with self.lock:
            self.log.append((time.time_ns(), action, detail))

    def actions(self):
        with self.lock:
            return [action for _, action, _ in self.log]

    def _reply(self, command):
        delay_ns = round(self.reply_delay * 1e9)
        deadline = self.transport.reply_deadline_ns if self.transport else None
        if deadline is not None and time.monotonic_ns() + delay_ns > deadline:
            time.sleep(max(0, deadline - time.monotonic_ns()) / 1e9)
            raise ConnectionFault(f'no reply to {command!r} by the supervision deadline')
        time.sleep(delay_ns / 1e9)

    def check_pwm(self, pwm):
        return ''

    def watchdog_problem(self, delay):
        return ''

    def connect_safe(self, setup):
        self._record('connect_safe')
        self.output = False
        if self.connect_error is not None:
            raise self.connect_error
        return 'Fake,Supply,0,1'

    def set_limits(self, max_voltage, max_current, ovp_margin):
        self._record('set_limits', (max_voltage, max_current, ovp_margin))
        self._reply('set_limits')

    def emergency_off(self):
        self._record('emergency_off')
        if not self.confirm_off:
            raise ConnectionFault('no reply to OUTP?')
        return True

    def disarm_watchdog(self):
        self._record('disarm_watchdog')

    def load(self, pwm, output_on, count=None):
        self._record('load', (pwm, count))
        self.output = True
        self._reply('load')
        if self.load_error:
            raise InstrumentError(self.load_error)

    def trigger(self):
        self._record('trigger')
        self._reply('trigger')

    def stop(self):
        self._record('stop')
        self.output = False
        self._reply('stop')

    def read_back(self):
        self._reply('read_back')
        if self.read_back_hook is not None:
            self.read_back_hook()
        if self.fail_next_readback:
            self.fail_next_readback = False
            raise ConnectionFault('peer gone')
        on = self.output and not self.readback_disabled
        return Readback(voltage=1.0 if on else 0.0, current=0.1 if on else 0.0,
                        current_limited=False, list_running=on, output_disabled=not on)


def wait_until(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    raise AssertionError('condition not reached')


def make_backend(watchdog_delay=1.0, shared_instrument=False, supervision_deadline=0.5):
    transport = FakeTransport()
    profile = FakeProfile(transport)
    setup = SupplySetup(1, 20.0, 2.0, watchdog_delay, shared_instrument=shared_instrument)
    backend = ScpiBackend(transport, profile, setup, readback_period=0.05, reconnect_initial=0.05,
                          reconnect_max=0.1, supervision_deadline=supervision_deadline)
    backend.start()
    wait_until(lambda: backend.status().connected)
    return backend, profile, transport
