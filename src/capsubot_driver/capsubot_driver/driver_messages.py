"""The messages driver_node publishes, built from what it knows (message classes only, no rclpy).

The driver's diagnostic status names its node, as every status of the suite does on the global
/diagnostics: `name` is '<fully qualified node name>: supply output' (what a monitor lists) and
`hardware_id` the fully qualified node name (whose it is), so the drivers of several robots
stay apart in a shared bag; the instrument's identity and resource are among the values.
"""
from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from capsubot_msgs.msg import SupplyState, VoltageSchedule

from .core import ScheduleEvent
from .driver_status import ERROR, OK, STALE, WARN, DriverReport

LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR,
          STALE: DiagnosticStatus.STALE}
DIAGNOSTIC_SUFFIX = ': supply output'


def stamp(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def schedule_message(event: ScheduleEvent, step: float) -> VoltageSchedule:
    """capsubot/schedule for `event` on the grid of `step` s."""
    pwm = event.pwm
    msg = VoltageSchedule()
    msg.header.stamp = stamp(event.stamp_ns)
    msg.sequence = event.sequence
    msg.start_time = stamp(event.start_ns)
    msg.step = float(step)
    msg.output_enabled = pwm is not None
    msg.reason = event.reason
    if pwm is not None:
        msg.voltages = pwm.voltages()
        msg.requested_period = pwm.requested_period
        msg.requested_duty = pwm.requested_duty
        msg.amplitude = pwm.amplitude
        msg.period = pwm.period
        msg.duty = pwm.duty
        msg.on_steps = pwm.on_steps
    return msg


def supply_state_message(report: DriverReport, now_ns: int, schedule_topic: str,
                         in_effect: ScheduleEvent | None, last_command_stamp: Time) -> SupplyState:
    """capsubot/supply_state: `report` at `now_ns`, with the schedule in effect then."""
    status = report.status
    msg = SupplyState()
    msg.header.stamp = stamp(now_ns)
    msg.backend = report.values['backend']
    msg.resource = report.resource(schedule_topic)
    msg.state = report.state()
    msg.fault = report.fault()
    msg.measured_voltage = math.nan
    msg.measured_current = math.nan
    if status is not None:
        msg.identity = status.identity
        msg.connected = status.connected
        msg.output_enabled = status.output_enabled
        msg.running = status.running
        msg.measured_voltage = status.measured_voltage
        msg.measured_current = status.measured_current
    if in_effect is not None:
        msg.schedule_sequence = in_effect.sequence
        if in_effect.pwm is not None and msg.running:
            msg.voltage_setpoint = in_effect.pwm.amplitude
            msg.period = in_effect.pwm.period
            msg.duty = in_effect.pwm.duty
    msg.stop_reason = report.stop_reason
    msg.last_rejection = report.last_rejection
    msg.last_command_stamp = last_command_stamp
    return msg


def diagnostics_message(report: DriverReport, node: str, now_ns: int) -> DiagnosticArray:
    """/diagnostics: the driver's status, named for its fully qualified `node` name."""
    values = report.diagnostic_values()
    level, message = report.verdict()
    entry = DiagnosticStatus(level=LEVELS[level], name=node + DIAGNOSTIC_SUFFIX, message=message,
                             hardware_id=node,
                             values=[KeyValue(key=k, value=v) for k, v in values.items()])
    array = DiagnosticArray(status=[entry])
    array.header.stamp = stamp(now_ns)
    return array
