"""The player's parameters: the spec table (no rclpy). All are read when it starts.

`playback_rate` is a speed factor (it was `rate`, which elsewhere in the suite means Hz; the
simulator calls its factor real_time_factor); the old name is refused with the new one.
"""
from __future__ import annotations

from capsubot_common.parameters import BOOL, DOUBLE, STRING, STRING_ARRAY, ParameterSpec, ParameterTable, RetiredName

PARAMETERS = ParameterTable('player', 'capsubot_bag', (
    ParameterSpec('bag', STRING, '', '', 'bag directory or .mcap file to replay'),
    ParameterSpec('playback_rate', DOUBLE, 1.0, '', 'replay speed factor: recorded intervals '
                  'are divided by it', range=(1e-3, 1e3)),
    ParameterSpec('loop', BOOL, False, '', 'start again from the beginning (and start_offset) '
                  'after the last message'),
    ParameterSpec('topics', STRING_ARRAY, [], '', 'topics to replay (empty list: all)'),
    ParameterSpec('start_offset', DOUBLE, 0.0, 's', 'after the first message of the bag to '
                  'start replay at', range=(0.0, 1e9)),
    ParameterSpec('clock', BOOL, False, '', 'publish /clock with the bag time being replayed'),
    ParameterSpec('clock_frequency', DOUBLE, 100.0, 'Hz', 'at which /clock is published when '
                  'clock is true', range=(0.1, 1e4)),
    ParameterSpec('start_paused', BOOL, False, '', 'start paused; call ~/resume to begin'),
    ParameterSpec('delay', DOUBLE, 0.0, 's', 'to wait after creating the publishers before '
                  'replay, so that subscribers can be discovered', range=(0.0, 3600.0)),
    ParameterSpec('replay_commands', BOOL, False, '', 'also replay the command topics (cmd_vel, '
                  "capsubot/pwm) and the driver's (capsubot/schedule, capsubot/supply_state, "
                  '/diagnostics, driver_node/...); refused, and replay stopped, while any node '
                  'in any namespace subscribes to a command topic or publishes a driver topic'),
), retired=(RetiredName('rate', 'playback_rate', 'a speed factor; *_rate is a rate in Hz'),))
