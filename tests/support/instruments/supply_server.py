"""The emulated supply's TCP server (instrument and control ports) and its command line; run as its own
process by SupplyEmulator (supply_emulator.py):

    python -m support.instruments.supply_server --port 0 [--channels 1] [--voltage-rating 20]

(from tests/). The first stdout line is `LISTENING <host> <port> <control port>`; nothing else goes
to stdout."""
from __future__ import annotations

import argparse
import signal
import socket
import sys
import threading
import time

from support.instruments.supply_instrument import Instrument

GARBAGE_REPLY = '#\x15GARBAGE~~%%'


class EmulatorServer:
    """The instrument port (faults apply) and the control port, with a 5 ms instrument tick.

    Each accept loop owns its listening socket: under REFUSE the instrument
    loop closes it (connections are refused by the kernel) and binds the same
    port again when the fault ends.
    """

    TICK_S = 0.005

    def __init__(self, host: str, port: int, control_port: int, instrument: Instrument):
        self.host = host
        self.instrument = instrument
        instrument.server = self
        self._lock = threading.Lock()
        self._clients: dict[socket.socket, bool] = {}  # socket -> is a control client
        self._stop = threading.Event()
        self._listener: socket.socket | None = self._listen(port)
        self.port = self._listener.getsockname()[1]
        self._control_listener = self._listen(control_port)
        self.control_port = self._control_listener.getsockname()[1]

    def _listen(self, port: int) -> socket.socket:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, port))
        listener.listen(16)
        listener.settimeout(0.02)
        return listener

    # -- accepting ---------------------------------------------------------
    def _accept_instrument(self) -> None:
        while not self._stop.is_set():
            refusing = self.instrument.fault_mode == 'REFUSE'
            if refusing and self._listener is not None:
                self._listener.close()
                self._listener = None
            elif not refusing and self._listener is None:
                try:
                    self._listener = self._listen(self.port)
                except OSError:
                    time.sleep(0.01)
                    continue
            if self._listener is None:
                time.sleep(0.01)
                continue
            try:
                sock, _ = self._listener.accept()
            except (TimeoutError, OSError):
                continue
            if self.instrument.fault_mode == 'DROP':
                sock.close()
                continue
            self._start_client(sock, control=False)

    def _accept_control(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._control_listener.accept()
            except (TimeoutError, OSError):
                continue
            self._start_client(sock, control=True)

    def _start_client(self, sock: socket.socket, control: bool) -> None:
        sock.settimeout(None)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._clients[sock] = control
        threading.Thread(target=self._serve, args=(sock, control), daemon=True).start()

    # -- one connection ----------------------------------------------------
    def _serve(self, sock: socket.socket, control: bool) -> None:
        buffer = b''
        try:
            while True:
                try:
                    chunk = sock.recv(65536)
                except OSError:
                    return
                if not chunk:
                    return
                buffer += chunk
                while not control and self.instrument.fault_mode == 'SILENT_ACCEPT':
                    time.sleep(self.TICK_S)  # not read: it waits, unexecuted, for the fault's end
                while b'\n' in buffer:
                    line, buffer = buffer.split(b'\n', 1)
                    text = line.decode('ascii', 'replace').strip()
                    if text and not self._answer(sock, text, control):
                        return
        finally:
            with self._lock:
                self._clients.pop(sock, None)
            sock.close()

    def _answer(self, sock: socket.socket, text: str, control: bool) -> bool:
        """Execute one line under the current fault; False when the connection is gone."""
        instrument = self.instrument
        vendor = text.upper().lstrip(':').startswith('EMUL')
        mode = 'NONE' if control or vendor else instrument.fault_mode
        if mode == 'HANG':
            return True  # the instrument's parser is frozen: nothing executed, nothing said
        replies = instrument.handle(text, sock, control=control)
        if not replies or mode == 'MUTE':
            return True
        if mode == 'GARBAGE':
            replies = [GARBAGE_REPLY]
        delay = 0.0 if control or vendor else instrument.reply_delay
        if mode == 'SLOW':
            delay = max(delay, instrument.fault_reply_delay)
        if delay:
            time.sleep(delay)
        try:
            sock.sendall((';'.join(replies) + '\n').encode('ascii', 'replace'))
        except OSError:
            return False
        return True

    # -- faults and bookkeeping --------------------------------------------
    def fault_changed(self, mode: str) -> None:
        """A fault began: DROP, REFUSE and HANG-free modes keep or cut the connections."""
        if mode in ('DROP', 'REFUSE'):
            self.disconnect_instrument_clients()

    def disconnect_instrument_clients(self) -> None:
        with self._lock:
            targets = [s for s, control in self._clients.items() if not control]
        for sock in targets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def connection_count(self) -> int:
        """Open connections on the instrument port."""
        with self._lock:
            return sum(1 for control in self._clients.values() if not control)

    def serve_forever(self) -> None:
        """Accept on both ports, tick the instrument until `close()` or KeyboardInterrupt."""
        for target in (self._accept_instrument, self._accept_control):
            threading.Thread(target=target, daemon=True).start()
        while not self._stop.is_set():
            time.sleep(self.TICK_S)
            with self.instrument.lock:
                self.instrument.update(time.monotonic_ns())

    def close(self) -> None:
        self._stop.set()
        for listener in (self._listener, self._control_listener):
            if listener is not None:
                listener.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description='A Keysight N6700-family supply emulator speaking SCPI over TCP.')
    parser.add_argument('--host', default='127.0.0.1')
    parser.add_argument('--port', type=int, default=0, help='instrument TCP port, 0 for a free one')
    parser.add_argument('--control-port', type=int, default=0, help='control TCP port, 0 for a free one')
    parser.add_argument('--channels', type=int, default=1)
    parser.add_argument('--voltage-rating', type=float, default=20.0, help='V (max programmable +2 %%)')
    parser.add_argument('--current-rating', type=float, default=5.0, help='A (max programmable +2 %%)')
    parser.add_argument('--load-resistance', type=float, default=8.0, help='ohm across each output')
    parser.add_argument('--model', default='N6700C')
    args = parser.parse_args(argv)
    instrument = Instrument(args.channels, args.voltage_rating, args.current_rating,
                            args.load_resistance, args.model)
    server = EmulatorServer(args.host, args.port, args.control_port, instrument)

    def terminate(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    print(f'LISTENING {args.host} {server.port} {server.control_port}', flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
