"""The interface every output backend implements, and the status it reports (no rclpy)."""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from ..core import ScheduleEvent
from ..schedule import PwmSchedule


@dataclass(frozen=True)
class BackendStatus:
    """What the backend knows about the output; NaN where unknown."""

    backend: str
    resource: str
    identity: str = ''
    connected: bool = False
    output_enabled: bool = False
    running: bool = False
    applied_sequence: int = 0
    measured_voltage: float = math.nan
    measured_current: float = math.nan
    current_limited: bool = False
    fault: str = ''
    fault_count: int = 0
    last_fault: str = ''
    fault_kind: str = ''
    consecutive_errors: int = 0
    instrument_errors: tuple[str, ...] = field(default_factory=tuple)
    trigger_lateness: float = math.nan  # s after the planned start the last trigger was sent
    late_schedules: int = 0
    late_cause: str = ''  # why the last late schedule started late
    reconnect_attempts: int = 0
    output_known: bool = True
    output_note: str = ''
    # monotonic ns after which the output state is unknown without a new confirmed reply
    # (None: not supervised, the output is off); not compared: it moves with every reply
    supervised_until_ns: int | None = field(default=None, compare=False)


class OutputBackend(ABC):
    """Common interface of the backends."""

    name = ''

    @abstractmethod
    def start(self) -> None:
        """Begin (connect, start worker threads); raises when the output cannot be reached."""

    @abstractmethod
    def check(self, pwm: PwmSchedule) -> str:
        """Why this backend cannot output `pwm`, '' if it can (checked before accepting)."""

    @abstractmethod
    def apply(self, event: ScheduleEvent) -> None:
        """Execute `event` from its start time on; returns at once."""

    def set_limits(self, max_voltage: float, max_current: float) -> None:  # noqa: B027 - optional: a no-op
        """New (tighter) limits to program into the output device, if it has any."""

    @abstractmethod
    def status(self) -> BackendStatus:
        """A snapshot of the output state."""

    @abstractmethod
    def close(self, timeout: float) -> bool:
        """Turn the output off and release the instrument; True when the off state is confirmed."""
