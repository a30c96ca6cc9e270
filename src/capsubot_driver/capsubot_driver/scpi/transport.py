"""SCPI over PyVISA with the pure-Python pyvisa-py backend (no rclpy).

`VisaTransport` opens one instrument (TCPIP SOCKET/INSTR, ASRL serial or
USB resource strings) and offers `write` and `query`. Every way the link can
fail -- refused, timed out, peer gone, a reply that does not belong to the
query -- surfaces as one `ConnectionFault`, after which the session is
closed: a fresh connection is the only safe way to get rid of a stale reply
that may still arrive after a timeout. pyvisa-py raises plain `OSError` for
some of these (ConnectionRefusedError on the first I/O of a SOCKET resource,
BrokenPipeError, ConnectionResetError), VisaIOError for others; both are
caught.

pyvisa-py leaves Nagle's algorithm on for SOCKET sessions (setting
VI_ATTR_TCPIP_NODELAY is not wired up in pyvisa-py 0.8), so a write followed
by another write waits for the delayed ACK of the first (~40 ms on Linux).
The profiles therefore send each configuration as one compound message
ending in a query (`...;:SYST:ERR?`): one segment, one reply.

`check_resource` tells a configuration error (a malformed resource string, an
interface pyvisa-py cannot drive here) from a link fault before anything is
opened, so the driver refuses to configure instead of retrying for ever; a
string pyvisa parses into something else than was meant (`host:5025:SOCKET`,
a port where a VXI-11 device name goes) is malformed too, and the message shows
the accepted forms. `last_io_ns` is when I/O last reached the instrument
(monotonic clock), which the backend needs to let the instrument's own I/O
watchdog expire.

`reply_deadline_ns` (monotonic, None: off) is the backend's supervision
deadline: while it is set, every read and write waits at most until then
(and never longer than `timeout`), and a reply that misses it is a
ConnectionFault saying so, however much of `timeout` was left.
"""
from __future__ import annotations

import importlib.util
import re
import threading
import time
from dataclasses import dataclass

import pyvisa
import pyvisa.constants
import pyvisa.errors


class ConnectionFault(Exception):
    """The instrument link failed; the session is closed and must be reopened."""


RESOURCE_EXAMPLES = ("'TCPIP::192.168.1.10::5025::SOCKET', 'TCPIP::192.168.1.10::inst0::INSTR', "
                     "'USB0::0x2A8D::0x0102::MY12345678::INSTR', 'ASRL/dev/ttyUSB0::INSTR'")
RESOURCE_FORMS = ('TCPIP[board]::HOST::PORT::SOCKET (raw SCPI socket, port 5025 on Keysight), '
                  'TCPIP[board]::HOST[::inst0|hislip0]::INSTR (VXI-11, HiSLIP), '
                  'USB[board]::VENDOR::PRODUCT::SERIAL[::INTERFACE]::INSTR, ASRL<port>::INSTR; '
                  f'e.g. {RESOURCE_EXAMPLES}')
# Python modules pyvisa-py needs per interface (distribution name for the message).
_INTERFACE_MODULES = {'ASRL': (('serial', 'pyserial'),), 'USB': (('usb', 'pyusb'),)}
_HOST = re.compile(r'[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?\Z')


def malformed_resource(resource: str, why: str) -> ValueError:
    """The error for a resource string that is not what was meant, with the accepted forms."""
    return ValueError(f'resource {resource!r} is malformed: {why}; accepted forms: {RESOURCE_FORMS}')


def _tcpip_problem(parsed) -> str:
    """Why a parsed TCPIP resource is not what anyone means ('' when it is fine)."""
    host = str(getattr(parsed, 'host_address', ''))
    if not _HOST.match(host):
        return (f'the host {host!r} is not a host name or IPv4 address (the parts of a resource '
                "are separated by '::', e.g. HOST::5025::SOCKET)")
    device = str(getattr(parsed, 'lan_device_name', ''))
    if device.isdigit():
        return (f'{device!r} stands where a VXI-11/HiSLIP device name (inst0, hislip0) goes; '
                f'a socket port needs the SOCKET suffix (TCPIP::{host}::{device}::SOCKET)')
    return ''


def check_resource(resource: str) -> None:
    """ValueError saying why `resource` cannot be opened here (syntax, missing VISA backend).

    TCPIP SOCKET/INSTR (VXI-11, HiSLIP) need nothing beyond pyvisa-py; ASRL
    needs PySerial, USB needs PyUSB and a libusb library; GPIB and VICP are
    not supported.
    """
    from pyvisa import rname
    try:
        parsed = rname.parse_resource_name(resource)
    except rname.InvalidResourceName as error:
        raise ValueError(f'resource {resource!r} is not a VISA resource string ({error}); '
                         f'accepted forms: {RESOURCE_FORMS}') from None
    kind = type(parsed).__name__
    if kind.startswith('TCPIP'):
        problem = _tcpip_problem(parsed)
        if problem:
            raise malformed_resource(resource, problem)
    if kind == 'TCPIPSocket':
        port = str(getattr(parsed, 'port', ''))
        if not (port.isdigit() and 1 <= int(port) <= 65535):
            raise ValueError(f'resource {resource!r}: the SOCKET port must be 1..65535, got {port!r}')
        return
    interface = next((name for name in ('TCPIP', 'ASRL', 'USB') if kind.startswith(name)), None)
    if interface is None:
        raise ValueError(f'resource {resource!r}: {kind} is not supported by the pyvisa-py '
                         f'backend used here; use {RESOURCE_EXAMPLES}')
    for module, distribution in _INTERFACE_MODULES.get(interface, ()):
        if importlib.util.find_spec(module) is None:
            raise ValueError(f'resource {resource!r} needs {distribution} for pyvisa-py '
                             f'(pip install {distribution}); it is not installed')
    if interface == 'USB':
        import usb.backend.libusb1
        if usb.backend.libusb1.get_backend() is None:
            raise ValueError(f'resource {resource!r} needs the libusb-1.0 library for PyUSB '
                             '(e.g. apt install libusb-1.0-0); it was not found')


def decode_escapes(text: str) -> str:
    r"""Termination strings as written in YAML/CLI ("\n", "\r\n") to the characters."""
    return text.encode('latin-1', 'backslashreplace').decode('unicode_escape')


@dataclass(frozen=True)
class VisaSettings:
    """How to reach the instrument; times in seconds, terminations as characters."""

    resource: str
    timeout: float = 2.0
    open_timeout: float = 2.0
    read_termination: str = '\n'
    write_termination: str = '\n'
    query_delay: float = 0.0
    visa_library: str = '@py'

    def __post_init__(self) -> None:
        if not self.resource.strip():
            raise ValueError('resource must be a VISA resource string, e.g. '
                             "'TCPIP::192.168.1.10::5025::SOCKET', got an empty string")
        for name in ('timeout', 'open_timeout'):
            if not getattr(self, name) > 0.0:
                raise ValueError(f'visa {name} must be > 0 s, got {getattr(self, name)!r}')
        if not self.query_delay >= 0.0:
            raise ValueError(f'query_delay must be >= 0 s, got {self.query_delay!r}')
        if not self.read_termination:
            raise ValueError('read_termination must not be empty (replies could not be framed)')


class VisaTransport:
    """One PyVISA session: `open`, `write`, `query`, `close`; thread-safe."""

    _RECOVERABLE = (OSError, pyvisa.errors.VisaIOError, pyvisa.errors.InvalidSession,
                    UnicodeDecodeError)

    def __init__(self, settings: VisaSettings, resource_manager=None):
        self.settings = settings
        self._resource_manager = resource_manager
        self._resource = None
        self._lock = threading.Lock()
        self._timeout_ms: int | None = None  # what the open session's timeout is set to
        self.last_io_ns = 0  # time.monotonic_ns() of the last I/O attempt (0: none yet)
        self.reply_deadline_ns: int | None = None  # see the module docstring

    @property
    def is_open(self) -> bool:
        return self._resource is not None

    def open(self) -> None:
        """Open the session (raises ConnectionFault); it is verified by the first query."""
        with self._lock:
            self._close_locked()
            try:
                if self._resource_manager is None:
                    self._resource_manager = pyvisa.ResourceManager(self.settings.visa_library)
                resource = self._resource_manager.open_resource(
                    self.settings.resource, open_timeout=round(self.settings.open_timeout * 1000))
                resource.read_termination = self.settings.read_termination
                resource.write_termination = self.settings.write_termination
                resource.timeout = round(self.settings.timeout * 1000)
                resource.query_delay = self.settings.query_delay
                self._timeout_ms = resource.timeout
            except self._RECOVERABLE as error:
                raise ConnectionFault(f'cannot open {self.settings.resource}: {error}') from error
            except ValueError as error:  # malformed resource string
                raise ConnectionFault(f'bad resource {self.settings.resource!r}: {error}') from error
            finally:
                self.last_io_ns = time.monotonic_ns()
            self._resource = resource

    def write(self, command: str) -> None:
        """Send one SCPI message (raises ConnectionFault)."""
        with self._lock:
            resource = self._require_open()
            by_deadline = self._set_timeout(resource, 0.0)
            try:
                resource.write(command)
            except self._RECOVERABLE as error:
                self._close_locked()
                raise self._fault('write', command, error, by_deadline) from error
            finally:
                self.last_io_ns = time.monotonic_ns()

    def query(self, command: str) -> str:
        """Send a query and return its reply without the termination (raises ConnectionFault)."""
        with self._lock:
            resource = self._require_open()
            by_deadline = self._set_timeout(resource, self.settings.query_delay)
            try:
                return resource.query(command).strip()
            except self._RECOVERABLE as error:
                self._close_locked()
                raise self._fault('query', command, error, by_deadline) from error
            finally:
                self.last_io_ns = time.monotonic_ns()

    def _set_timeout(self, resource, query_delay: float) -> bool:
        """Give the session the I/O timeout of this call: `timeout`, or less when the reply
        deadline comes first (less `query_delay`, slept before the read); True in that case."""
        timeout_ms = round(self.settings.timeout * 1000)
        by_deadline = False
        if self.reply_deadline_ns is not None:
            remaining_ms = (self.reply_deadline_ns - time.monotonic_ns()) / 1e6 - query_delay * 1e3
            if remaining_ms < timeout_ms:
                timeout_ms, by_deadline = max(1, round(remaining_ms)), True
        if timeout_ms != self._timeout_ms:
            resource.timeout = timeout_ms
            self._timeout_ms = timeout_ms
        return by_deadline

    @staticmethod
    def _fault(action: str, command: str, error: Exception, by_deadline: bool) -> ConnectionFault:
        timed_out = getattr(error, 'error_code', None) == pyvisa.constants.StatusCode.error_timeout
        if by_deadline and timed_out:
            return ConnectionFault(f'no reply to {command!r} by the supervision deadline: the '
                                   'supply answers too late to be supervised')
        return ConnectionFault(f'{action} {command!r} failed: {error}')

    def fail(self, reason: str) -> ConnectionFault:
        """Close the session after a protocol-level problem (e.g. a stale reply); returns the fault."""
        with self._lock:
            self._close_locked()
        return ConnectionFault(reason)

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def _require_open(self):
        if self._resource is None:
            raise ConnectionFault(f'{self.settings.resource} is not open')
        return self._resource

    def _close_locked(self) -> None:
        resource, self._resource = self._resource, None
        self._timeout_ms = None
        if resource is not None:
            try:
                resource.close()
            except self._RECOVERABLE:
                pass
