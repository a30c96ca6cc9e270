"""The Keysight N6700 profile's SCPI, against a recording fake transport."""
import pytest

from capsubot_driver.schedule import quantise
from capsubot_driver.scpi import (
    ConnectionFault,
    InstrumentError,
    KeysightN6700,
    SupplySetup,
    decode_escapes,
    make_profile,
)
from capsubot_driver.scpi.transport import VisaSettings


class FakeIO:
    """Records messages; answers queries from a table, SYST:ERR? from an error queue."""

    def __init__(self, replies=None, errors=None):
        self.sent: list[str] = []
        self.replies = {'*IDN?': 'Keysight Technologies,N6700C,MY1,D.01', 'VOLT? MAX,(@2)': '20.4',
                        'CURR? MAX,(@2)': '5.1', 'VOLT:PROT? MAX,(@2)': '24.5',
                        'OUTP? (@2)': '0', **(replies or {})}
        self.errors = list(errors or [])
        self.failed = ''

    def write(self, command):
        self.sent.append(command)

    def query(self, command):
        self.sent.append(command)
        if command.endswith('SYST:ERR?'):
            return self.errors.pop(0) if self.errors else '+0,"No error"'
        return self.replies[command]

    def commands(self) -> list[str]:
        """Every command sent, compound messages split at ';'."""
        return [part.lstrip(':') for message in self.sent for part in message.split(';')]

    def fail(self, reason):
        self.failed = reason
        return ConnectionFault(reason)


READ_BACK = 'MEAS:VOLT? (@2);:MEAS:CURR? (@2);:STAT:OPER:COND? (@2)'
SETUP = SupplySetup(channel=2, max_voltage=20.0, max_current=1.5, watchdog_delay=1)


def test_connect_forces_the_output_off_before_programming_limits_and_watchdog():
    io = FakeIO()
    identity = KeysightN6700(io, channel=2).connect_safe(SETUP)
    assert identity.startswith('Keysight')
    sent = io.commands()
    assert sent.index('OUTP OFF,(@2)') < sent.index('CURR 1.5,(@2)')
    assert sent.index('ABOR:TRAN (@2)') < sent.index('OUTP OFF,(@2)')
    assert sent.index('OUTP OFF,(@2)') < sent.index('VOLT:PROT 20.5,(@2)') < sent.index(
        'OUTP:PROT:CLE (@2)')
    for command in ('*CLS', 'VOLT 0,(@2)', 'TRIG:TRAN:SOUR BUS,(@2)', 'OUTP:PROT:WDOG:DEL 1',
                    'OUTP:PROT:WDOG ON', 'OUTP:PROT:CLE (@2)', 'LIST:TERM:LAST OFF,(@2)'):
        assert command in sent
    assert sent[-1] == 'SYST:ERR?'


def test_on_a_shared_instrument_connect_keeps_to_the_watchdog_delay_another_driver_armed():
    import dataclasses
    shared = dataclasses.replace(SETUP, shared_instrument=True)
    io = FakeIO(replies={'OUTP:PROT:WDOG?': '0'})
    KeysightN6700(io, channel=2).connect_safe(shared)  # first driver: arms it
    assert 'OUTP:PROT:WDOG ON' in io.commands()
    io = FakeIO(replies={'OUTP:PROT:WDOG?': '1', 'OUTP:PROT:WDOG:DEL?': '1'})
    KeysightN6700(io, channel=2).connect_safe(shared)  # same delay: fine
    io = FakeIO(replies={'OUTP:PROT:WDOG?': '1', 'OUTP:PROT:WDOG:DEL?': '5'})
    with pytest.raises(InstrumentError, match='armed with 5 s by another driver'):
        KeysightN6700(io, channel=2).connect_safe(shared)
    assert 'CURR 1.5,(@2)' not in io.commands(), 'nothing programmed'


def test_connect_refuses_limits_beyond_the_rating():
    io = FakeIO(replies={'VOLT? MAX,(@2)': '8.16'})
    with pytest.raises(InstrumentError, match='max_voltage 20 V above the rating of channel 2: 8.16 V'):
        KeysightN6700(io, channel=2).connect_safe(SETUP)


def test_connect_refuses_an_over_voltage_protection_beyond_its_range():
    io = FakeIO(replies={'VOLT:PROT? MAX,(@2)': '20.2'})
    with pytest.raises(InstrumentError, match='max_voltage \\+ ovp_margin = 20.5 V above the range'):
        KeysightN6700(io, channel=2).connect_safe(SETUP)


@pytest.mark.parametrize('delay, problem', [(1.0, ''), (3600.0, ''), (0.0, ''),
                                            (1.5, 'whole seconds'), (0.5, 'whole seconds'),
                                            (4000.0, 'whole seconds')])
def test_the_watchdog_delay_is_whole_seconds(delay, problem):
    found = KeysightN6700(FakeIO(), channel=2).watchdog_problem(delay)
    assert (problem in found) if problem else found == ''


def test_emergency_off_writes_the_off_commands_then_asks_the_output_state():
    io = FakeIO()
    assert KeysightN6700(io, channel=2).emergency_off()
    assert io.sent == ['ABOR:TRAN (@2);:VOLT 0,(@2);:OUTP OFF,(@2);:VOLT:MODE FIX,(@2)',
                       'OUTP? (@2)']
    assert not KeysightN6700(FakeIO(replies={'OUTP? (@2)': '1'}), channel=2).emergency_off()


def test_tighter_limits_program_current_and_over_voltage_protection():
    io = FakeIO()
    KeysightN6700(io, channel=2).set_limits(12.0, 1.0, 0.5)
    assert io.sent == ['CURR 1,(@2);:VOLT:PROT 12.5,(@2);:SYST:ERR?']


def test_load_aborts_sets_zero_fixed_level_and_uploads_a_two_step_list():
    io = FakeIO()
    KeysightN6700(io, channel=2).load(quantise(0.06, 0.7, 12.5), output_on=False)
    # Compound messages ending in SYST:ERR? (one TCP segment, one reply each); the output
    # goes on only after the instrument accepted the list, a protection latched while it was
    # off (e.g. the watchdog while the driver was stopped) cleared first.
    assert io.sent == [
        'ABOR:TRAN (@2);:VOLT 0,(@2);:LIST:VOLT 12.5,0,(@2);:LIST:DWEL 0.042000,0.018000,(@2);'
        ':LIST:COUN INF,(@2);:VOLT:MODE LIST,(@2);:SYST:ERR?',
        'OUTP:PROT:CLE (@2);:OUTP ON,(@2);:INIT:TRAN (@2);:SYST:ERR?']


def test_a_list_the_instrument_refuses_never_turns_the_output_on():
    io = FakeIO(errors=['-222,"Data out of range"'])
    with pytest.raises(InstrumentError, match='-222'):
        KeysightN6700(io, channel=2).load(quantise(0.06, 0.7, 12.5), output_on=False)
    assert 'OUTP ON,(@2)' not in io.commands()


def test_load_with_output_already_on_does_not_toggle_it():
    io = FakeIO()
    KeysightN6700(io, channel=2).load(quantise(0.06, 0.7, 12.5), output_on=True)
    assert 'OUTP ON,(@2)' not in io.commands()


def test_instrument_errors_are_drained_and_raised_after_a_configuration():
    io = FakeIO(errors=['-222,"Data out of range"', '-221,"Settings conflict"'])
    with pytest.raises(InstrumentError, match='-222,"Data out of range"; -221') as caught:
        KeysightN6700(io, channel=2).load(quantise(0.06, 0.7, 12.5), output_on=True)
    assert caught.value.errors == [(-222, 'Data out of range'), (-221, 'Settings conflict')]
    assert io.commands().count('SYST:ERR?') == 3


def test_a_reply_of_the_wrong_shape_is_a_stale_reply_connection_fault():
    io = FakeIO(errors=['+1.20000000E+01'])
    with pytest.raises(ConnectionFault, match='stale reply'):
        KeysightN6700(io, channel=2).stop()
    assert 'SYST:ERR?' in io.failed
    io = FakeIO(replies={READ_BACK: '+0,"No error"'})
    with pytest.raises(ConnectionFault, match='stale reply'):
        KeysightN6700(io, channel=2).read_back()


def test_read_back_decodes_measurements_and_status_bits():
    io = FakeIO(replies={READ_BACK: '+1.19E+01;+1.5E+00;66'})
    readback = KeysightN6700(io, channel=2).read_back()
    assert readback.voltage == pytest.approx(11.9) and readback.current == pytest.approx(1.5)
    assert readback.current_limited and readback.list_running and not readback.output_disabled


def test_check_pwm_enforces_dwell_resolution_and_range():
    profile = KeysightN6700(FakeIO())
    assert profile.check_pwm(quantise(0.06, 0.7, 1.0)) == ''
    # 0.3 s dwells need 10 us resolution; a 1.5 us step gives 300.0015 ms off-time: not representable.
    assert 'resolution' in profile.check_pwm(quantise(0.6000015, 0.5, 1.0, step=1.5e-6))
    assert 'above the keysight_n6700 maximum' in profile.check_pwm(quantise(600.0, 0.5, 1.0, step=1.0))


def test_stop_turns_everything_off():
    io = FakeIO()
    KeysightN6700(io, channel=1).stop()
    assert io.commands() == ['ABOR:TRAN (@1)', 'VOLT 0,(@1)', 'OUTP OFF,(@1)', 'VOLT:MODE FIX,(@1)',
                             'SYST:ERR?']


def test_trigger_checks_the_error_queue_in_the_same_message():
    io = FakeIO(errors=['-211,"Trigger ignored"'])
    with pytest.raises(InstrumentError, match='-211'):
        KeysightN6700(io, channel=1).trigger()
    assert io.sent[0] == 'TRIG:TRAN (@1);:SYST:ERR?'


def test_the_trigger_starts_only_its_own_channel_and_a_shared_list_runs_out():
    io = FakeIO()
    profile = KeysightN6700(io, channel=2)
    profile.trigger()
    assert io.sent[0] == 'TRIG:TRAN (@2);:SYST:ERR?', 'never *TRG: it starts every channel'
    profile.load(quantise(0.1, 0.3, 5.0), output_on=True, count=10)
    assert 'LIST:COUN 10,(@2)' in io.commands() and 'INIT:TRAN (@2)' in io.commands()
    io = FakeIO()
    KeysightN6700(io, channel=2).load(quantise(0.1, 0.3, 5.0), output_on=True)
    assert 'LIST:COUN INF,(@2)' in io.commands()
    with pytest.raises(InstrumentError, match='list count'):
        KeysightN6700(FakeIO(), channel=2).load(quantise(0.1, 0.3, 5.0), output_on=True, count=5000)


def test_profiles_are_looked_up_by_name():
    assert isinstance(make_profile('keysight_n6700', FakeIO(), 3), KeysightN6700)
    with pytest.raises(ValueError, match=r"profile must be one of \['keysight_n6700'\]"):
        make_profile('rigol', FakeIO())


def test_visa_settings_validate_and_terminations_decode():
    assert decode_escapes('\\r\\n') == '\r\n'
    with pytest.raises(ValueError, match='resource'):
        VisaSettings(resource=' ')
    with pytest.raises(ValueError, match='timeout'):
        VisaSettings(resource='ASRL1::INSTR', timeout=0.0)


@pytest.mark.parametrize('resource, problem', [
    ('TCPIP::192.0.2.10::5025::SOCKET', ''),
    ('TCPIP::192.0.2.10::inst0::INSTR', ''),
    ('ASRL/dev/ttyUSB0::INSTR', ''),
    ('TCPIP::192.0.2.10::99999::SOCKET', 'port must be 1..65535'),
    ('TCPIP::host::x::SOCKET', 'port must be 1..65535'),
    ('GPIB0::5::INSTR', 'not supported by the pyvisa-py backend'),
    ('192.0.2.10:5025', 'is not a VISA resource string'),
    # Parsed by pyvisa, but as something else than was meant:
    ('TCPIP0::127.0.0.1:5025:SOCKET', r"malformed: the host '127.0.0.1:5025:SOCKET' is not a "
     r"host name.*accepted forms: TCPIP\[board\]::HOST::PORT::SOCKET"),
    ('TCPIP0::127.0.0.1::5025', r"malformed: '5025' stands where a VXI-11/HiSLIP device name.*"
     r"TCPIP::127.0.0.1::5025::SOCKET.*accepted forms"),
    ('TCPIP::192.0.2.10::hislip0::INSTR', ''),
    ('TCPIP0::supply-3.lab.example::5025::SOCKET', ''),
])
def test_resource_strings_are_checked_before_anything_opens(resource, problem):
    from capsubot_driver.scpi.transport import check_resource
    if problem:
        with pytest.raises(ValueError, match=problem):
            check_resource(resource)
    else:
        check_resource(resource)


def test_a_missing_visa_backend_library_is_named(monkeypatch):
    import importlib.util

    from capsubot_driver.scpi import transport
    real = importlib.util.find_spec
    monkeypatch.setattr(transport.importlib.util, 'find_spec',
                        lambda name, *a: None if name == 'serial' else real(name, *a))
    with pytest.raises(ValueError, match=r'needs pyserial for pyvisa-py \(pip install pyserial\)'):
        transport.check_resource('ASRL/dev/ttyUSB0::INSTR')


def test_pyserial_and_pyusb_are_installed_for_pyvisa_py():
    import importlib.util
    assert importlib.util.find_spec('serial') and importlib.util.find_spec('usb')


def test_direct_access_builds_the_driver_settings_and_reports_a_dead_link():
    from capsubot_driver.scpi.direct import output_off_directly, settings_from_parameters
    settings = settings_from_parameters({'resource': 'TCPIP::127.0.0.1::1::SOCKET',
                                         'visa_timeout': 0.2, 'read_termination': '\\r\\n'})
    assert settings.timeout == 0.2 and settings.read_termination == '\r\n'
    off, text = output_off_directly({'resource': 'TCPIP::127.0.0.1::1::SOCKET',
                                     'visa_open_timeout': 0.2, 'visa_timeout': 0.2}, turn_off=True)
    assert not off and text.startswith('could not reach TCPIP::127.0.0.1::1::SOCKET')
    off, text = output_off_directly({}, turn_off=False)
    assert not off and 'cannot address the supply' in text
