"""The supervision deadline (backends/supervision.py) and when a start is late (list_timing.py):
a supply that answers too late is a lost link, a worker that did not run reads back first, a
trigger is late by when it was sent, not by its confirmation's round trip."""
import time

import pytest
import pyvisa.constants
import pyvisa.errors
from scpi_fakes import make_backend, wait_until

from capsubot_driver.backends import BackendStatus
from capsubot_driver.backends.list_timing import late_start
from capsubot_driver.backends.supervision import Supervision, SupervisionLapse
from capsubot_driver.core import DriverCore, Limits
from capsubot_driver.scpi.transport import ConnectionFault, VisaSettings, VisaTransport

DEADLINE = 0.2  # s, with the fakes' 0.05 s read-back period


def driver_core(lead_time=0.005):
    return DriverCore(0.001, Limits(20.0, 0.01, 1.0), lead_time=lead_time, command_timeout=10.0)


def running_backend(**options):
    backend, profile, transport = make_backend(supervision_deadline=DEADLINE, **options)
    core = driver_core()
    event = core.command(0.06, 0.5, 10.0, time.time_ns())
    backend.apply(event)
    wait_until(lambda: backend.status().running)
    return backend, profile, core


@pytest.mark.parametrize('reply_delay', [0.9 * DEADLINE, 1.5 * DEADLINE])
def test_replies_later_than_the_deadline_are_a_lost_link_whatever_visa_timeout_is(reply_delay):
    backend, profile, _ = running_backend()
    try:
        # The fakes have no I/O timeout at all: only the deadline can call these replies late.
        profile.reply_delay = reply_delay
        wait_until(lambda: backend.status().fault_count == 1, timeout=5.0)
        status = backend.status()
        assert status.fault_kind == 'link' and 'supervision deadline' in status.fault, status
        assert not status.connected and not status.running
        assert 'emergency_off' in profile.actions()  # off on a fresh connection at once
    finally:
        profile.reply_delay = 0.0
        backend.close(2.0)


def test_replies_within_the_deadline_are_healthy():
    backend, profile, _ = running_backend()
    try:
        profile.reply_delay = 0.02  # a slow LAN, well inside 0.2 s
        time.sleep(0.5)
        status = backend.status()
        assert status.fault_count == 0 and status.running and status.output_known, status
    finally:
        profile.reply_delay = 0.0
        backend.close(2.0)


def test_a_worker_that_did_not_run_reads_back_first_then_turns_the_output_off():
    backend, profile, core = running_backend()
    try:
        profile.readback_disabled = True  # meanwhile the supply's watchdog turned it off
        stops = profile.actions().count('stop')
        backend.supervision.confirmed_ns -= 3_000_000_000  # as after 3 s of SIGSTOP
        wait_until(lambda: backend.status().fault_count == 1)
        status = backend.status()
        assert status.fault_kind == 'supervision' and status.connected, status
        assert 'no confirmed reply for 3.' in status.fault
        assert 'turned it off by itself' in status.fault
        assert not status.output_enabled and status.output_known
        assert profile.actions().count('stop') == stops + 1
        off = core.force_off('fault', time.time_ns())
        backend.apply(off)
        wait_until(lambda: backend.status().applied_sequence == off.sequence)
    finally:
        backend.close(2.0)


def test_an_off_that_arrives_while_the_worker_handles_a_protection_fault_is_applied():
    """The node's off (its latch) may arrive during the read-back that finds the output off:
    it must count as done, or the node waits its whole off timeout for nothing."""
    backend, profile, core = running_backend()
    try:
        off = core.force_off('deactivate', time.time_ns())

        def arrive_during_the_read_back():
            profile.read_back_hook = None
            backend.apply(off)
        profile.readback_disabled = True
        profile.read_back_hook = arrive_during_the_read_back
        wait_until(lambda: backend.status().fault_kind == 'protection')
        wait_until(lambda: backend.status().applied_sequence == off.sequence, timeout=1.0)
    finally:
        backend.close(2.0)


def test_the_status_says_the_output_is_unknown_once_the_deadline_has_passed():
    supervision = Supervision(0.5, 0.2)
    status = BackendStatus('scpi', 'r', connected=True, output_enabled=True,
                           supervised_until_ns=1_500_000_000)
    assert supervision.stale(status, 1_500_000_000) is status
    stale = supervision.stale(status, 4_000_000_000)
    assert not stale.output_known and 'no confirmed reply for 3.00 s' in stale.output_note
    assert stale.fault.startswith('supervision lapsed')
    assert supervision.stale(BackendStatus('scpi', 'r', connected=True), 9 * 10**9).output_known
    supervision.confirm(1_000_000_000)
    assert supervision.reply_deadline_ns(True) == 1_500_000_000
    assert supervision.reply_deadline_ns(False) is None
    # The next question comes early enough for its reply to have 0.1 s before the deadline.
    assert supervision.ask_in_ns(1_100_000_000, 200_000_000, True) == 200_000_000
    assert supervision.ask_in_ns(1_300_000_000, 200_000_000, True) == 100_000_000
    assert supervision.ask_in_ns(1_450_000_000, 200_000_000, True) == 0
    assert supervision.ask_in_ns(1_450_000_000, 200_000_000, False) == 200_000_000
    supervision.check(1_500_000_000, True)
    supervision.check(9_000_000_000, False)  # the output is off: nothing to supervise
    with pytest.raises(SupervisionLapse, match='0.60 s'):
        supervision.check(1_600_000_000, True)
    with pytest.raises(ValueError, match='longer than the read-back period'):
        Supervision(0.2, 0.2)


def test_a_trigger_is_late_by_when_it_went_out_not_by_its_confirmation():
    # Every reply, the trigger's error check too, takes 20 ms: far more than a thread wakes
    # late on a busy machine, so the round trip would show in every lateness if it counted.
    backend, profile, _ = make_backend(shared_instrument=True)
    try:
        profile.reply_delay = 0.02
        event = driver_core(lead_time=0.1).command(0.1, 0.3, 10.0, time.time_ns())
        backend.apply(event)
        wait_until(lambda: profile.actions().count('trigger') >= 3, timeout=5.0)  # 2 re-arms
        wait_until(lambda: backend.status().running)
        status = backend.status()
        assert status.applied_sequence == event.sequence
        assert status.trigger_lateness < profile.reply_delay, status
        assert status.late_schedules < 3, status  # all of them, when the round trip counted
    finally:
        profile.reply_delay = 0.0
        backend.close(2.0)


def test_a_load_that_does_not_fit_the_off_time_makes_a_late_start_that_says_why():
    backend, profile, _ = make_backend()
    core = driver_core()
    try:
        backend.apply(core.command(0.06, 0.95, 10.0, time.time_ns()))  # 3 ms off-time
        wait_until(lambda: backend.status().running)
        late = backend.status().late_schedules  # the first start may be late on a busy machine
        profile.reply_delay = 0.02  # the load of the next list takes 20 ms
        backend.apply(core.command(0.1, 0.5, 10.0, time.time_ns()))
        wait_until(lambda: backend.status().late_schedules == late + 1)
        cause = backend.status().late_cause
        assert "longer to load a list than the running list's last off-time" in cause, cause
    finally:
        profile.reply_delay = 0.0
        backend.close(2.0)


@pytest.mark.parametrize('times, cause', [
    ((10_000_000, 0, 5_000_000, 10_500_000), ''),                  # within one 1 ms step
    ((10_000_000, 12_000_000, 13_000_000, 14_000_000), 'schedule_lead_time is shorter'),
    ((10_000_000, 0, 13_000_000, 14_000_000), 'longer to load a list than'),
    ((10_000_000, 0, 5_000_000, 14_000_000), 'did not run on time'),
])
def test_late_start_names_the_cause(times, cause):
    found = late_start(*times, step_ns=1_000_000, change=True)
    assert (cause in found) if cause else found == ''


class SlowResource:
    """A pyvisa resource whose replies take `delay` s; its timeout in ms, as pyvisa's."""

    def __init__(self, delay):
        self.delay, self.timeout, self.timeouts = delay, 2000, []

    def query(self, command):
        self.timeouts.append(self.timeout)
        if self.delay * 1000 > self.timeout:
            time.sleep(self.timeout / 1000)
            raise pyvisa.errors.VisaIOError(pyvisa.constants.StatusCode.error_timeout)
        time.sleep(self.delay)
        return 'reply\n'

    def close(self):
        pass


class OneResource:
    def __init__(self, resource):
        self.resource = resource

    def open_resource(self, name, open_timeout):
        return self.resource


def test_the_transport_cuts_a_query_short_at_the_reply_deadline():
    resource = SlowResource(0.3)
    transport = VisaTransport(VisaSettings('TCPIP::127.0.0.1::5025::SOCKET', timeout=2.0),
                              OneResource(resource))
    transport.open()
    assert transport.query('*IDN?') == 'reply'  # no deadline: visa_timeout (2 s) holds
    transport.open()
    transport.reply_deadline_ns = time.monotonic_ns() + 100_000_000
    begin = time.monotonic()
    with pytest.raises(ConnectionFault, match='by the supervision deadline: the supply answers'):
        transport.query('MEAS:VOLT? (@1)')
    assert time.monotonic() - begin < 0.25 and resource.timeouts[-1] <= 100
    assert not transport.is_open  # a late reply may still come: only a fresh session is safe
    transport.open()
    transport.reply_deadline_ns = None
    resource.delay = 0.0
    assert transport.query('*IDN?') == 'reply' and resource.timeouts[-1] == 2000
