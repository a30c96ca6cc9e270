"""controller_node's parameters: the spec table (no rclpy).

The model.* parameters are the robot the map is for (capsubot_sim.sim_parameters.model_specs,
read-only, defaults from model_file). `command_timeout` is the name the driver has for the
same idea (it was `cmd_timeout`; the old name is refused with the new one as a hint).
"""
from __future__ import annotations

from capsubot_common.parameters import BOOL, DOUBLE, STRING, ParameterSpec, ParameterTable, RetiredName
from capsubot_sim.sim_parameters import MODEL_FILE_DESCRIPTION, model_specs

from . import closed_loop, defaults

PARAMETERS = ParameterTable('controller_node', 'capsubot_controller', (
    ParameterSpec('map_file', STRING, '', '', 'velocity map file (capsubot map build); empty: '
                  'the default map for model.* and amplitude, built on first use into the cache'),
    ParameterSpec('policy', STRING, 'nearest', '', 'nearest: any (T, tau) of the map; '
                  'fixed_period: T where |V| is largest, only the duty varied (paper sect. 8)',
                  choices=defaults.POLICIES),
    ParameterSpec('tolerance', DOUBLE, defaults.DEFAULT_TOLERANCE, 'm/s', 'open loop: points '
                  'this close to the best match count as equal; the lowest energy per metre '
                  'among them wins', range=(0.0, 1.0)),
    ParameterSpec('hysteresis', DOUBLE, defaults.DEFAULT_HYSTERESIS, 'm/s', 'open loop: the '
                  'current point is kept while its V is within this of the command',
                  range=(0.0, 1.0)),
    ParameterSpec('closed_loop', BOOL, False, '', 'correct the map target by the velocity '
                  'measured from tracking (integral action) along the flank of V(tau) at the '
                  'fastest period, alternating two neighbouring duties period by period; false: '
                  'open loop'),
    ParameterSpec('integral_gain', DOUBLE, closed_loop.DEFAULT_INTEGRAL_GAIN, '1/s',
                  'Ki of target = v + Ki * integral(v - v_measured)', range=(1e-6, 100.0)),
    ParameterSpec('velocity_window', DOUBLE, closed_loop.DEFAULT_WINDOW, 's', 'the measured '
                  'velocity averages over the whole PWM periods spanning at least this long',
                  range=(1e-3, 60.0)),
    ParameterSpec('command_timeout', DOUBLE, 1.0, 's', 'no cmd_vel for this long stops the '
                  'output (0 = never)', range=(0.0, 3600.0)),
    ParameterSpec('publish_rate', DOUBLE, 20.0, 'Hz', "the PWM command is re-sent and the "
                  "status published at this rate (faster than 1 / the driver's "
                  'command_timeout)', range=(0.1, 1000.0)),
    ParameterSpec('amplitude', DOUBLE, defaults.DEFAULT_AMPLITUDE, 'V', 'on-voltage of the '
                  'PWM; the map must have been built for it', range=(1e-3, 1000.0),
                  read_only=True),
    ParameterSpec('model_file', STRING, '', '', MODEL_FILE_DESCRIPTION, read_only=True),
    *model_specs(read_only=True, note='the robot the map is for (a model map_file built for '
                 'other values is refused)'),
), retired=(RetiredName('cmd_timeout', 'command_timeout', "one name with the driver's"),))
