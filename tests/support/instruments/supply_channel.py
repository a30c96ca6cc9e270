"""One output channel of the emulated supply: fixed settings, the voltage list, the transient system
and the output at its terminals."""
from __future__ import annotations

from support.instruments.scpi_syntax import ScpiError

MAX_LIST_STEPS = 512
MAX_DWELL_S = 262.144
MAX_LIST_COUNT = 4096
INFINITE_COUNT = 9.9e37


class Channel:
    """One output channel: fixed settings, list, transient system, output."""

    def __init__(self, number: int, voltage_rating: float, current_rating: float):
        self.number = number
        self.voltage_max = 1.02 * voltage_rating
        self.current_max = 1.02 * current_rating
        self.ovp_max = 1.2 * voltage_rating
        self.reset()

    def reset(self) -> None:
        self.output_on = False
        self.protection_latched = False
        self.protection = ''  # what latched the output off: 'watchdog' or 'over-voltage'
        self.ovp_level = self.ovp_max
        self.voltage = 0.0
        self.current_limit = min(1.0, self.current_max)
        self.volt_mode = 'FIX'
        self.list_volt = [0.0]
        self.list_dwel = [0.001]
        self.list_count: float = 1
        self.list_step = 'AUTO'
        self.list_term_last = False
        self.trigger_source = 'BUS'
        self.transient = 'idle'
        self.trigger_monotonic_ns = 0
        self.triggered_at: float | None = None
        self.trigger_count = 0
        self.triggered_by_command = 0  # by TRIG:TRAN naming this channel
        self.completed_count = 0

    def list_period_ns(self) -> int:
        steps = max(len(self.list_volt), len(self.list_dwel))
        dwel = self.list_dwel if len(self.list_dwel) == steps else self.list_dwel * steps
        return sum(round(d * 1e9) for d in dwel)

    def update(self, now_ns: int) -> None:
        """Complete a finite list whose time is over."""
        if self.transient != 'running' or self.list_count >= INFINITE_COUNT:
            return
        total = self.list_period_ns() * int(self.list_count)
        if now_ns - self.trigger_monotonic_ns >= total:
            self.transient = 'idle'
            self.completed_count += 1

    def list_position(self, now_ns: int) -> int:
        """Index of the list step being output (-1 when no list runs)."""
        if self.transient != 'running':
            return -1
        steps = max(len(self.list_volt), len(self.list_dwel))
        dwel = self.list_dwel if len(self.list_dwel) == steps else self.list_dwel * steps
        period = self.list_period_ns()
        if period <= 0:
            return steps - 1
        phase = (now_ns - self.trigger_monotonic_ns) % period
        elapsed = 0
        for index, dwell in enumerate(dwel):
            elapsed += round(dwell * 1e9)
            if phase < elapsed:
                return index
        return steps - 1

    def programmed_voltage(self, now_ns: int) -> float:
        index = self.list_position(now_ns)
        if index < 0:
            return self.voltage
        return self.list_volt[index] if len(self.list_volt) > 1 else self.list_volt[0]

    def effective_on(self) -> bool:
        """True while the terminals are live (relay on, no protection latched)."""
        return self.output_on and not self.protection_latched

    def over_voltage(self, now_ns: int) -> bool:
        """The programmed output (fixed level, or any step of a running list) exceeds VOLT:PROT."""
        if not self.effective_on():
            return False
        if self.transient == 'running' and max(self.list_volt) > self.ovp_level:
            return True
        return self.programmed_voltage(now_ns) > self.ovp_level

    def output(self, now_ns: int, load_resistance: float) -> tuple[float, float, bool]:
        """(volts, amperes, current limited) at the terminals."""
        if not self.output_on or self.protection_latched:
            return 0.0, 0.0, False
        volts = self.programmed_voltage(now_ns)
        amps = volts / load_resistance
        if amps > self.current_limit:
            return self.current_limit * load_resistance, self.current_limit, True
        return volts, amps, False


def idle(channel: Channel, what: str) -> None:
    if channel.transient != 'idle':
        raise ScpiError(-221, f'{what} while the list is {channel.transient} (ABOR:TRAN first)')


def rounded_dwell(value: float) -> float:
    resolution, limit = 1e-6, 0.262144
    while value > limit * (1 + 1e-12) and resolution < 1e-3:
        resolution *= 10
        limit *= 10
    return round(round(value / resolution) * resolution, 9)
