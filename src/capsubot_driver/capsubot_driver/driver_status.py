"""What driver_node reports about the output: its state, fault and diagnostics (no rclpy).

`DriverReport` is what the node knows at one moment (its lifecycle state, why the output
is latched off, why configure failed, the backend's BackendStatus or None without a
backend, the counters and the parameter values); its methods give what supply_state and
/diagnostics say, so that both say the same and the rules have unit tests.

The reported state is 'fault' while inactive or active with the output latched off or the
supply not connected: what a node reports is what the output does.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

OK, WARN, ERROR, STALE = 'ok', 'warn', 'error', 'stale'  # diagnostic levels


@dataclasses.dataclass(frozen=True)
class DriverReport:
    """One moment of driver_node (see the module docstring); `status` a BackendStatus."""

    lifecycle: str
    latched: str
    configure_error: str
    status: Any
    values: Mapping[str, Any]
    rejections: int = 0
    last_rejection: str = ''
    stop_reason: str = ''

    def state(self) -> str:
        """supply_state.state: the lifecycle state, or 'fault' (module docstring)."""
        if self.lifecycle in ('inactive', 'active') and (
                self.latched or (self.status is not None and not self.status.connected)):
            return 'fault'
        return self.lifecycle

    def fault(self) -> str:
        """supply_state.fault: the backend's fault, else why the output is latched off or
        why configure failed."""
        fault = self.status.fault if self.status is not None else ''
        if self.latched:
            return fault or self.latched
        if self.configure_error and self.lifecycle == 'unconfigured':
            return f'configure failed: {self.configure_error}'
        return fault

    def resource(self, schedule_topic: str) -> str:
        """supply_state.resource: the backend's, else the configured supply or the topic the
        simulator executes."""
        if self.status is not None:
            return self.status.resource
        return self.values['resource'] if self.values['backend'] == 'scpi' else schedule_topic

    def verdict(self) -> tuple[str, str]:
        """(level, message) of the driver's diagnostic status."""
        status = self.status
        if status is None:
            if self.configure_error:
                return ERROR, f'configure failed: {self.configure_error}'
            return STALE, f'{self.lifecycle}: no backend'
        if self.latched:
            return ERROR, f'output latched off: {self.latched}'
        if not status.connected:
            return ERROR, f'not connected: {status.fault or "connecting"}'
        if status.fault or status.current_limited:
            return WARN, status.fault or 'supply in current limit'
        return OK, f'{self.lifecycle}, output ' + ('running' if status.running else 'off')

    def diagnostic_values(self) -> dict[str, str]:
        """The key-value pairs of the driver's diagnostic status, with units."""
        status, values = self.status, self.values
        return {
            'backend': values['backend'], 'state': self.state(),
            'lifecycle': self.lifecycle, 'latched': self.latched,
            'resource': status.resource if status else values['resource'],
            'identity': status.identity if status else '',
            'connected': str(bool(status and status.connected)),
            'output_enabled': str(bool(status and status.output_enabled)),
            'running': str(bool(status and status.running)),
            'output_known': str(bool(status is None or status.output_known)),
            'output_note': status.output_note if status else '',
            'max_voltage': f'{values["max_voltage"]:g} V',
            'max_current': f'{values["max_current"]:g} A',
            'min_period': f'{values["min_period"]:g} s',
            'max_period': f'{values["max_period"]:g} s',
            'command_timeout': f'{values["command_timeout"]:g} s',
            'instrument_watchdog_delay': f'{values["instrument_watchdog_delay"]:g} s',
            'supervision_deadline': f'{values["supervision_deadline"]:g} s',
            'limits_hit': 'current limit (CC)' if status and status.current_limited else '',
            'rejected_commands': str(self.rejections),
            'last_rejection': self.last_rejection, 'stop_reason': self.stop_reason,
            'fault': status.fault if status else self.configure_error,
            'last_fault': status.last_fault if status else '',
            'faults': str(status.fault_count if status else 0),
            'instrument_errors': ' | '.join(status.instrument_errors) if status else '',
            'late_schedules': str(status.late_schedules if status else 0),
            'late_cause': status.late_cause if status else '',
            'measured_voltage': f'{status.measured_voltage:.4g} V' if status else 'nan',
            'measured_current': f'{status.measured_current:.4g} A' if status else 'nan',
            'trigger_lateness': f'{status.trigger_lateness * 1e3:.3f} ms' if status else 'nan',
        }
