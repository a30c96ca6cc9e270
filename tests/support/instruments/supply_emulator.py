"""A Keysight N6700-family supply emulator speaking SCPI over TCP (test instrument only).

It runs as its own process (supply_server.py); tests use `SupplyEmulator`
below, which starts it, learns the ports and talks to the control port. The
modules: scpi_syntax (headers, errors, parameters), supply_channel (one
output), supply_instrument (the mainframe and dispatch), supply_commands (the
command table), supply_server (the TCP ports and the command line).

Two ports:
- the instrument port is what the driver connects to; it is subject to the
  injected faults below, and what arrives there is the instrument's SCPI I/O
  (it feeds the I/O watchdog, setting commands are logged);
- the control port is the test's back door: the same commands, never faulted,
  never counted as I/O, not logged.

What it enforces, as the instrument does (error numbers of IEEE 488.2/SCPI):
- headers in short or long form, optional nodes, `;`-separated commands;
  unknown header -113, bad syntax -102, wrong data type -104, missing
  parameter -109, bad enumeration -224;
- ranges: VOLT/LIST:VOLT 0..102 % of the voltage rating, CURR 0..102 % of
  the current rating, VOLT:PROT 0..120 % of the rating, LIST:DWEL
  0..262.144 s (rounded to 1 us below 0.262144 s, 10/100/1000 us per decade
  above), LIST:COUN 1..4096|INF, a channel that does not exist: -222; lists
  longer than 512 steps: -223;
- the list state machine: INIT:TRAN needs VOLT:MODE LIST and list lengths
  that agree (equal or 1), else -221; INIT while initiated -213; *TRG with
  nothing initiated -211; changing list data or VOLT:MODE while the list is
  initiated or running -221 (emulator rule: the driver must ABOR first);
  `*TRG` triggers every channel initiated with TRIG:TRAN:SOUR BUS,
  `TRIG:TRAN (@n)` the listed channels only (whatever their source; -211 for
  a listed channel not initiated);
  ABOR:TRAN returns the output to the fixed VOLT level; the list runs in real
  time and completes after LIST:COUN repetitions (LIST:TERM:LAST OFF);
- protections that latch the output off (OUTP? unchanged) until
  OUTP:PROT:CLE: the I/O watchdog (OUTP:PROT:WDOG, :DEL 1..3600 s) after no
  SCPI I/O on the instrument port for the delay, and over-voltage (VOLT:PROT)
  when the programmed output (fixed level or any list step) exceeds it;
- the error queue (20 entries, -350 on overflow), *CLS, *RST;
- a resistive load (--load-resistance) and constant-current limiting for
  MEAS:VOLT?/MEAS:CURR? and the CV/CC bits of STAT:OPER:COND?.

Test hooks (vendor commands; on the instrument port they do not count as I/O):
- `EMUL:STATE? (@n)` one line of JSON: the channel state, the setting-command
  log (`log`: all channels), the channel's own log (`channel_log`: [wall time,
  command] of every setting command that names the channel or no channel),
  `triggered_by_command` (triggers of the channel by a command naming it),
  every error ever queued, and `output_events` (wall time, on/off, cause) of
  every change of the channel's effective output;
- several instrument-port connections at once (as the N6700's socket
  sessions): each line of one connection executes whole, and any
  connection's I/O feeds the one (global) I/O watchdog;
- `EMUL:DELAY <s>` delays the replies to all other queries;
- `EMUL:DISCONNECT` closes every instrument-port connection (peer gone);
- `EMUL:FAULT <mode>[,<seconds>[,<reply delay s>]]` injects a fault on the
  instrument port, for the given time (then the link returns by itself) or
  until `EMUL:FAULT NONE`: DROP (every connection is closed, new ones too),
  REFUSE (connections refused: nothing listens), HANG (nothing is executed
  or answered, no I/O: the watchdog runs on), MUTE (commands executed, no
  reply), GARBAGE (commands executed, every reply is noise), SLOW (replies
  after the reply delay, default 2 s), SILENT_ACCEPT (connections, new ones
  too, are accepted but nothing is read from them: no I/O, the watchdog runs
  on; what arrived meanwhile is executed, in order, when the fault ends);
- `EMUL:ERROR <header>,<code>` makes every command with that header (e.g.
  `LIST:VOLT,-222`) fail with that error instead of executing;
  `EMUL:ERROR NONE` clears it.
"""
from __future__ import annotations

import json
import os
import pathlib
import select
import socket
import subprocess
import sys

TESTS = pathlib.Path(__file__).resolve().parents[2]
"""tests/: the emulator's process runs `python -m support.instruments.supply_server` from there."""


class SupplyEmulator:
    """The emulator as a subprocess, for tests and benchmarks.

    `start()` launches it (port 0 = a free port the first time, the same
    instrument port again after `kill()`), `query`/`write` talk to its control
    port (never faulted, no I/O for the watchdog), `state()` returns the parsed
    `EMUL:STATE?`, `fault()` and `inject_error()` inject faults.
    """

    def __init__(self, log_dir: os.PathLike, port: int = 0, extra_args: tuple[str, ...] = ()):
        self.log_dir = pathlib.Path(log_dir)
        self.port = port
        self.control_port = 0
        self.extra_args = tuple(extra_args)
        self.process: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._buffer = b''
        self._starts = 0

    @property
    def resource(self) -> str:
        return f'TCPIP::127.0.0.1::{self.port}::SOCKET'

    def start(self, timeout: float = 10.0) -> SupplyEmulator:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._starts += 1
        log = open(self.log_dir / f'supply_emulator_{self._starts}.log', 'wb')
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'support.instruments.supply_server', '--port', str(self.port),
             *self.extra_args], cwd=TESTS, stdout=subprocess.PIPE, stderr=log, start_new_session=True)
        log.close()
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        line = self.process.stdout.readline().decode() if ready else ''
        if not line.startswith('LISTENING'):
            self.kill()
            raise RuntimeError(f'supply emulator did not start (got {line!r})')
        self.port, self.control_port = int(line.split()[2]), int(line.split()[3])
        return self

    def __enter__(self) -> SupplyEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _connection(self) -> socket.socket:
        if self._sock is None:
            self._sock = socket.create_connection(('127.0.0.1', self.control_port), timeout=5.0)
            self._buffer = b''
        return self._sock

    def write(self, command: str) -> None:
        """Send a command and wait until the emulator has executed it."""
        self._connection().sendall(command.encode('ascii') + b'\n')
        self.state()

    def query(self, command: str) -> str:
        sock = self._connection()
        sock.sendall(command.encode('ascii') + b'\n')
        while b'\n' not in self._buffer:
            chunk = sock.recv(65536)
            if not chunk:
                self._drop_connection()
                raise ConnectionError('emulator closed the connection')
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b'\n', 1)
        return line.decode('ascii')

    def state(self, channel: int = 1) -> dict:
        return json.loads(self.query(f'EMUL:STATE? (@{channel})'))

    def fault(self, mode: str, seconds: float | None = None,
              reply_delay: float | None = None) -> float | None:
        """Inject a fault on the instrument port (see EMUL:FAULT); returns the wall-clock
        time the emulator began it (None for NONE)."""
        args = [mode] + ([f'{seconds:g}'] if seconds is not None else [])
        if reply_delay is not None:
            args += ([] if seconds is not None else ['3600']) + [f'{reply_delay:g}']
        self._connection().sendall(('EMUL:FAULT ' + ','.join(args)).encode('ascii') + b'\n')
        return self.state()['fault_started_at']

    def inject_error(self, header: str, code: int) -> None:
        """Every command with this header fails with `code` (see EMUL:ERROR)."""
        self.write(f'EMUL:ERROR {header},{code}')

    def reset(self) -> None:
        """*RST, empty error queue, no reply delay, no injected fault or error."""
        self.write('EMUL:FAULT NONE;EMUL:ERROR NONE;EMUL:DELAY 0')
        self.write('*RST;*CLS')

    def _drop_connection(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def kill(self) -> None:
        """SIGKILL, as if the instrument vanished; `start()` brings it back on the same port."""
        self._drop_connection()
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=5)
        if self.process is not None and self.process.stdout:
            self.process.stdout.close()

    def stop(self) -> None:
        self._drop_connection()
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        if self.process is not None and self.process.stdout:
            self.process.stdout.close()
