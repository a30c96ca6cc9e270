"""The supply emulator enforces the N6700 rules; transport and profile work against it over TCP."""
import socket
import time

import pytest

from capsubot_driver.schedule import quantise
from capsubot_driver.scpi import ConnectionFault, KeysightN6700, SupplySetup, VisaSettings, VisaTransport
from support.instruments.supply_emulator import SupplyEmulator
from support.processes import wait_for


@pytest.fixture(scope='module')
def emulator(tmp_path_factory):
    with SupplyEmulator(tmp_path_factory.mktemp('emulator')) as instance:
        yield instance


@pytest.fixture
def supply(emulator):
    emulator.reset()
    return emulator


def errors(emulator) -> list[str]:
    found = []
    while True:
        reply = emulator.query('SYST:ERR?')
        if reply.startswith('+0'):
            return found
        found.append(reply)


@pytest.mark.parametrize('command, code', [
    ('FOO:BAR 1', '-113'),
    ('LIST:VOLT 21,0,(@1)', '-222'),           # above 102 % of the 20 V rating
    ('VOLT -1,(@1)', '-222'),
    ('CURR 6,(@1)', '-222'),                    # above 102 % of 5 A
    ('LIST:DWEL 263,(@1)', '-222'),             # above 262.144 s
    ('LIST:COUN 5000,(@1)', '-222'),            # above 4096
    ('LIST:VOLT ' + ','.join(['1'] * 513) + ',(@1)', '-223'),
    ('LIST:VOLT 1,0,(@3)', '-222'),             # no channel 3
    ('LIST:VOLT abc,(@1)', '-104'),
    ('OUTP MAYBE,(@1)', '-224'),
    ('INIT:TRAN (@1)', '-221'),                 # VOLT:MODE is FIX after *RST
    ('*TRG', '-211'),                           # nothing initiated
    ('LIST:VOLT 1,0', '-109'),                  # channel list missing
])
def test_emulator_queues_standard_scpi_errors(supply, command, code):
    supply.write(command)
    queued = errors(supply)
    assert len(queued) == 1 and queued[0].startswith(code + ','), queued


def test_list_lengths_must_agree_and_running_lists_cannot_be_edited(supply):
    supply.write('LIST:VOLT 1,2,3,(@1);LIST:DWEL 0.1,0.2,(@1);VOLT:MODE LIST,(@1);INIT:TRAN (@1)')
    assert errors(supply)[0].startswith('-221')
    supply.write('LIST:DWEL 0.1,0.2,0.3,(@1);INIT:TRAN (@1);*TRG')
    assert errors(supply) == []
    supply.write('LIST:VOLT 0,0,0,(@1)')
    assert errors(supply)[0].startswith('-221')
    supply.write('INIT:TRAN (@1)')
    assert errors(supply)[0].startswith('-213')
    supply.write('ABOR:TRAN (@1);LIST:VOLT 0,0,0,(@1)')
    assert errors(supply) == []


def test_error_queue_overflows_with_minus_350(supply):
    supply.write(';'.join(['FOO'] * 25))
    queued = errors(supply)
    assert len(queued) == 20 and queued[-1].startswith('-350')


def test_dwell_is_rounded_to_the_instrument_resolution(supply):
    supply.write('LIST:DWEL 0.0420004,0.5000049,(@1)')
    assert [float(v) for v in supply.query('LIST:DWEL? (@1)').split(',')] == \
        pytest.approx([0.042, 0.50000], abs=1e-12)


def test_finite_list_runs_in_time_then_returns_to_the_fixed_level(supply):
    supply.write('VOLT 1,(@1);OUTP ON,(@1);LIST:VOLT 5,2,(@1);LIST:DWEL 0.05,0.05,(@1);'
                 'LIST:COUN 3,(@1);VOLT:MODE LIST,(@1);INIT:TRAN (@1)')
    assert supply.state()['transient'] == 'initiated'
    assert float(supply.query('MEAS:VOLT? (@1)')) == pytest.approx(1.0)
    supply.write('*TRG')
    assert supply.state()['running']
    wait_for(lambda: supply.state()['output_voltage'] == 2.0, 5, what='second list step')
    wait_for(lambda: supply.state()['transient'] == 'idle', 5, what='list completion')
    state = supply.state()
    assert state['completed_count'] == 1 and state['output_voltage'] == pytest.approx(1.0)
    assert errors(supply) == []


def test_current_limit_and_status_bits(supply):
    # 8 ohm load: 12 V wants 1.5 A; with a 1 A limit the supply goes CC at 8 V.
    supply.write('CURR 1,(@1);VOLT 12,(@1);OUTP ON,(@1)')
    assert float(supply.query('MEAS:CURR? (@1)')) == pytest.approx(1.0)
    assert float(supply.query('MEAS:VOLT? (@1)')) == pytest.approx(8.0)
    assert int(supply.query('STAT:OPER:COND? (@1)')) & 2
    supply.write('OUTP OFF,(@1)')
    assert int(supply.query('STAT:OPER:COND? (@1)')) & 4
    assert float(supply.query('MEAS:VOLT? (@1)')) == 0.0


def test_io_watchdog_latches_the_output_off(supply):
    supply.write('VOLT 5,(@1);OUTP ON,(@1);OUTP:PROT:WDOG:DEL 1;OUTP:PROT:WDOG ON')
    assert supply.state()['output_voltage'] == 5.0
    # EMUL:STATE? polling is not I/O for the watchdog.
    wait_for(lambda: supply.state()['protection_latched'], 5, what='watchdog trip')
    assert supply.query('OUTP? (@1)') == '1'
    assert float(supply.query('MEAS:VOLT? (@1)')) == 0.0
    supply.write('OUTP:PROT:WDOG OFF;OUTP:PROT:CLE (@1)')
    assert float(supply.query('MEAS:VOLT? (@1)')) == 5.0


def test_profile_runs_a_pwm_list_on_the_emulator(supply):
    transport = VisaTransport(VisaSettings(resource=supply.resource, timeout=2.0))
    transport.open()
    profile = KeysightN6700(transport, channel=1)
    identity = profile.connect_safe(SupplySetup(1, max_voltage=20.0, max_current=2.0,
                                                watchdog_delay=0))
    assert 'N6700C' in identity
    profile.load(quantise(0.06, 0.7, 12.0), output_on=False)
    state = supply.state()
    assert state['transient'] == 'initiated' and state['output'] and state['output_voltage'] == 0.0
    profile.trigger()  # ends with a SYST:ERR? round trip on the profile's own connection
    state = supply.state()
    assert state['running'] and state['list_volt'] == [12.0, 0.0]
    assert state['list_dwel'] == pytest.approx([0.042, 0.018]) and state['list_count'] == 'INF'
    assert profile.read_back().list_running
    profile.stop()  # ends with SYST:ERR? round trips
    state = supply.state()
    assert not state['output'] and state['transient'] == 'idle' and state['queued_errors'] == 0
    transport.close()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_transport_turns_refused_connections_into_connection_faults():
    transport = VisaTransport(VisaSettings(resource=f'TCPIP::127.0.0.1::{_free_port()}::SOCKET',
                                           timeout=0.5))
    with pytest.raises(ConnectionFault, match='Connection refused|refused'):
        transport.open()
        transport.query('*IDN?')
    assert not transport.is_open


def test_transport_timeout_closes_the_session_so_a_stale_reply_is_never_read(supply):
    transport = VisaTransport(VisaSettings(resource=supply.resource, timeout=0.2))
    transport.open()
    assert transport.query('*IDN?').startswith('Keysight')
    supply.write('EMUL:DELAY 0.5')
    with pytest.raises(ConnectionFault, match='query'):
        transport.query('MEAS:VOLT? (@1)')
    assert not transport.is_open
    supply.write('EMUL:DELAY 0')
    time.sleep(0.4)  # let the late reply go out on the old connection
    transport.open()
    assert transport.query('*IDN?').startswith('Keysight')  # not the stale MEAS reply
    transport.close()


def test_transport_reports_a_vanished_peer(supply):
    transport = VisaTransport(VisaSettings(resource=supply.resource, timeout=0.5))
    transport.open()
    transport.query('*IDN?')
    assert supply.state()['connections'] == 1
    supply.write('EMUL:DISCONNECT')
    wait_for(lambda: supply.state()['connections'] == 0, 5, what='disconnect')
    with pytest.raises(ConnectionFault):
        transport.query('*IDN?')
        transport.query('*IDN?')


# -- injected faults (what the driver's fault tests rely on) ------------------

def _instrument(supply, timeout=0.3) -> socket.socket:
    return socket.create_connection(('127.0.0.1', supply.port), timeout=timeout)


def _connects(supply) -> bool:
    try:
        _instrument(supply).close()
    except ConnectionRefusedError:
        return False
    return True


def _ask(sock: socket.socket, command: str) -> bytes:
    sock.sendall(command.encode() + b'\n')
    return sock.recv(4096)


def test_mute_executes_commands_but_never_answers(supply):
    supply.fault('MUTE')
    with _instrument(supply) as sock:
        sock.sendall(b'VOLT 3,(@1);OUTP ON,(@1)\n')
        with pytest.raises(socket.timeout):
            _ask(sock, '*IDN?')
    assert supply.state()['output'] is True  # executed
    supply.fault('NONE')
    with _instrument(supply) as sock:
        assert _ask(sock, '*IDN?').startswith(b'Keysight')


def test_hang_executes_nothing_and_the_watchdog_runs_on(supply):
    supply.write('VOLT 5,(@1);OUTP ON,(@1);OUTP:PROT:WDOG:DEL 1;OUTP:PROT:WDOG ON')
    started = supply.fault('HANG')
    with _instrument(supply) as sock:
        sock.sendall(b'OUTP OFF,(@1)\n')  # not executed: the parser is frozen
        with pytest.raises(socket.timeout):
            _ask(sock, '*IDN?')
    state = wait_for(lambda: (lambda s: s if s['protection_latched'] else None)(supply.state()),
                     5, what='watchdog trip')
    assert state['output'] is True and state['protection'] == 'watchdog'
    off = [e for e in state['output_events'] if not e[1]]
    assert off and off[-1][2] == 'watchdog' and off[-1][0] - started <= 1.0 + 0.05


def test_silent_accept_accepts_but_reads_nothing_until_the_fault_ends(supply):
    supply.write('VOLT 5,(@1);OUTP ON,(@1);OUTP:PROT:WDOG:DEL 1;OUTP:PROT:WDOG ON')
    started = supply.fault('SILENT_ACCEPT', 0.6)
    with _instrument(supply, timeout=3.0) as sock:  # accepted: the connection opens
        sock.sendall(b'OUTP OFF,(@1)\n')
        time.sleep(0.3)
        assert supply.state()['output'] is True  # not read: not executed, no I/O
        assert _ask(sock, '*IDN?').startswith(b'Keysight')  # in order, once the fault ended
        assert time.time() - started >= 0.6
    state = supply.state()
    assert state['output'] is False and not state['protection_latched'], state
    off = [t for t, command in state['channel_log'] if command == 'OUTP OFF,(@1)']
    assert off and off[-1] - started >= 0.6 - 0.01, (off, started)


def test_garbage_replies_are_noise_and_slow_replies_are_late(supply):
    supply.fault('GARBAGE')
    with _instrument(supply) as sock:
        assert _ask(sock, '*IDN?') == b'#\x15GARBAGE~~%%\n'
    supply.fault('SLOW', 5, reply_delay=0.6)
    with _instrument(supply, timeout=2.0) as sock:
        begin = time.monotonic()
        assert _ask(sock, '*IDN?').startswith(b'Keysight')
        assert time.monotonic() - begin >= 0.6


def test_refuse_and_drop_close_the_link_until_the_fault_ends(supply):
    with _instrument(supply) as sock:
        assert _ask(sock, '*IDN?').startswith(b'Keysight')
        supply.fault('REFUSE', 0.5)
        assert sock.recv(10) == b''  # the existing connection is closed
    with pytest.raises(ConnectionRefusedError):
        _instrument(supply).close()
    wait_for(lambda: supply.state()['fault_mode'] == 'NONE', 5, what='the fault to end')
    wait_for(lambda: _connects(supply), 5, what='listening again')
    with _instrument(supply) as sock:
        assert _ask(sock, '*IDN?').startswith(b'Keysight')
    supply.fault('DROP', 0.5)
    with _instrument(supply) as sock:
        assert sock.recv(10) == b''  # accepted, then closed at once
    time.sleep(0.6)
    with _instrument(supply) as sock:
        assert _ask(sock, '*IDN?').startswith(b'Keysight')


def test_injected_errors_replace_the_command(supply):
    supply.inject_error('LIST:VOLT', -222)
    with _instrument(supply) as sock:
        assert _ask(sock, 'LIST:VOLT 5,0,(@1);SYST:ERR?').startswith(b'-222,')
        assert supply.state()['list_volt'] == [0.0]
        supply.write('LIST:VOLT 4,0,(@1)')  # the control port is never faulted
        assert supply.state()['list_volt'] == [4.0, 0.0]
        supply.write('EMUL:ERROR NONE')
        assert _ask(sock, 'LIST:VOLT 5,0,(@1);SYST:ERR?').startswith(b'+0,')
    assert supply.state()['list_volt'] == [5.0, 0.0]


def test_over_voltage_protection_latches_the_output_off(supply):
    supply.write('VOLT:PROT 10,(@1)')
    assert float(supply.query('VOLT:PROT? (@1)')) == 10.0
    supply.write('VOLT 8,(@1);OUTP ON,(@1)')
    assert supply.state()['live']
    supply.write('VOLT 12,(@1)')
    state = supply.state()
    assert not state['live'] and state['protection'] == 'over-voltage'
    assert [e[1:] for e in state['output_events'][-2:]] == [[True, 'command'], [False, 'over-voltage']]
    supply.write('VOLT 8,(@1);OUTP:PROT:CLE (@1)')
    assert supply.state()['live']
