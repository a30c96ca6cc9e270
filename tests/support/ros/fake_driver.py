"""A stand-in for driver_node in the test process: it takes PWM commands and answers on
capsubot/supply_state the way driver_node does (the command's stamp echoed, the rejection
or '', the lifecycle state), and can be told to latch its output off when a chosen command
arrives, or to reject one: what a commander (`capsubot sweep`, `drive`, `pwm`) must follow.
"""
from __future__ import annotations

import math
import threading

from capsubot_common import names, ros_topics, topics
from capsubot_msgs.msg import PwmCommand, SupplyState

LATCH_REASON = 'latched: watchdog: no command for 0.50 s'


class FakeDriver:
    """On `client` (support.ros.client.TestClient): latch_when(command) -> bool latches the
    output off at the first command it holds for; reject_when(command) -> str rejects it."""

    def __init__(self, client, namespace: str = names.ROOT, latch_when=None, reject_when=None):
        self.client = client
        self.latch_when = latch_when or (lambda command: False)
        self.reject_when = reject_when or (lambda command: '')
        self.state = 'active'
        self.stop_reason = ''
        self.commands: list[PwmCommand] = []
        self.lock = threading.Lock()
        self.publisher = ros_topics.publisher(client.node, topics.SUPPLY_STATE,
                                              name=topics.SUPPLY_STATE.qualified(namespace))
        ros_topics.subscription(client.node, topics.PWM, self._on_pwm, name=topics.PWM.qualified(namespace))
        self._publish(None, '')

    def _on_pwm(self, command: PwmCommand) -> None:
        with self.lock:
            self.commands.append(command)
        rejection = ''
        if self.state == 'active' and command.amplitude > 0.0 and self.latch_when(command):
            self.state, self.stop_reason = 'fault', LATCH_REASON
        if self.state != 'active':
            if command.amplitude > 0.0:
                rejection = (f'driver_node is inactive: output latched off ({self.stop_reason[9:]}); '
                             're-arm it with `capsubot driver activate`: command ignored')
        else:
            rejection = self.reject_when(command)
        self._publish(command, rejection)

    def _publish(self, command: PwmCommand | None, rejection: str) -> None:
        message = SupplyState(backend='sim', identity='fake driver', connected=True,
                              output_enabled=self.state == 'active', running=self.state == 'active',
                              state=self.state, stop_reason=self.stop_reason, last_rejection=rejection,
                              measured_voltage=math.nan, measured_current=math.nan)
        if command is not None:
            message.header.stamp = command.header.stamp
            message.last_command_stamp = command.header.stamp
        self.publisher.publish(message)

    def received(self) -> list[PwmCommand]:
        with self.lock:
            return list(self.commands)
