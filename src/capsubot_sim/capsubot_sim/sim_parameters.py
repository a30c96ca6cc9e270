"""sim_node's parameters: the spec table, the settings they make and the rules between them
(no rclpy).

The model.* parameters (`model_specs`, also controller_node's) take their defaults from
`model_file` when the node starts (`model_defaults`); a model.* parameter given
explicitly overrides the file (`model_override_note` says which did). The ranges of the
model.* parameters are wide sanity bounds; ModelParams' own validation applies on top.

real_time_factor, end_time, start_paused, pacing and lockstep_participants belong to the
clock owner: on the wall clock (publish_clock false), or following another simulator's
/clock, they must keep their idle values (`wall_clock_conflict`).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from capsubot_common.parameters import BOOL, DOUBLE, INTEGER, STRING, STRING_ARRAY, ParameterSpec, ParameterTable

from .model import CapsuleState, ModelParams, load_model_file
from .model.params import DESCRIPTIONS, FIELDS, UNITS
from .simulator import SupplySettings, TrackingSettings

MODEL_PREFIX = 'model.'
# Sanity ranges of the model.* parameters (the model's own validation applies on top).
MODEL_RANGES = {
    'M': (1e-4, 100.0), 'm': (1e-4, 100.0), 'c': (1e-3, 1e6), 'F0': (0.0, 1000.0),
    'mu': (0.0, 10.0), 'g': (0.01, 100.0), 'nominal_voltage': (0.01, 1000.0),
    'coil_time_constant': (0.0, 10.0), 'force_exponent': (0.1, 10.0),
    'force_gradient': (-1e4, 1e4), 'stop_backward': (0.0, 1.0), 'stop_forward': (0.0, 1.0),
    'restitution': (0.0, 1.0), 'air_gap': (0.0, 1.0), 'inductance_gap_share': (0.0, 1.0),
}
SUPPLY_FIELDS = ('step', 'max_voltage', 'voltage_tolerance')
SIMULATED_TIME_ONLY = {'real_time_factor': 1.0, 'end_time': 0.0, 'start_paused': False,
                       'pacing': 'wall', 'lockstep_participants': []}
PACINGS = ('wall', 'lockstep')
MODEL_FILE_DESCRIPTION = (
    'model file (YAML with a model: mapping, SI units; capsubot identify --out writes one): '
    'the defaults of the model.* parameters; empty: Table 1 and the ideal solenoid. A model.* '
    'parameter given explicitly overrides the file')


def model_specs(read_only: bool, note: str) -> tuple[ParameterSpec, ...]:
    """The model.* parameters, defaults from model_file (Table 1 without one); `note` ends
    each description (what a change means to the node)."""
    table1 = ModelParams()
    return tuple(ParameterSpec(MODEL_PREFIX + name, DOUBLE, getattr(table1, name), UNITS[name],
                               f'{DESCRIPTIONS[name]}; {note}', range=MODEL_RANGES[name],
                               read_only=read_only, default_from='model_file')
                 for name in FIELDS)


PARAMETERS = ParameterTable('sim_node', 'capsubot_sim', (
    ParameterSpec('model_file', STRING, '', '', MODEL_FILE_DESCRIPTION, read_only=True),
    ParameterSpec('max_voltage', DOUBLE, 20.0, 'V', 'highest voltage the simulated supply '
                  'outputs; schedules above it are rejected; applies to schedules received '
                  'afterwards', range=(0.01, 1000.0)),
    ParameterSpec('voltage_tolerance', DOUBLE, 0.001, 'V', 'programming resolution: samples '
                  'within it below 0 V or above max_voltage are output as 0 V or max_voltage, '
                  'further out rejected', range=(0.0, 1.0)),
    ParameterSpec('step', DOUBLE, 0.001, 's', 'duration of one supply list sample; schedules '
                  'must use it (within 1 ns)', range=(1e-6, 10.0), read_only=True),
    ParameterSpec('state_rate', DOUBLE, 1000.0, 'Hz', 'rate of capsubot/state in simulated time',
                  range=(1.0, 100000.0), read_only=True),
    ParameterSpec('tracking_rate', DOUBLE, 240.0, 'Hz', 'camera rate of capsubot/tracking in '
                  'simulated time', range=(1.0, 100000.0), read_only=True),
    ParameterSpec('tracking_noise', DOUBLE, 0.0, 'm', 'standard deviation of the Gaussian noise '
                  'on each marker position', range=(0.0, 1.0)),
    ParameterSpec('seed', INTEGER, 0, '', 'seed of the tracking noise generator '
                  '(numpy.random.Generator)', range=(0, 2**31 - 1), read_only=True),
    ParameterSpec('housing_marker_offset', DOUBLE, 0.0, 'm', 'housing marker position minus x',
                  range=(-100.0, 100.0)),
    ParameterSpec('core_marker_offset', DOUBLE, 0.0, 'm', 'core marker position minus (x + xi)',
                  range=(-100.0, 100.0)),
    ParameterSpec('publish_clock', BOOL, False, '', 'false: run on the wall clock; true: '
                  'simulated time from 0, published on /clock, paced by real_time_factor',
                  read_only=True),
    ParameterSpec('real_time_factor', DOUBLE, 1.0, '', 'simulated seconds per wall second with '
                  'publish_clock (1.0 = real time, 0 = as fast as possible)',
                  range=(0.0, 1000.0)),
    ParameterSpec('pacing', STRING, 'wall', '', 'with publish_clock: wall = simulated time at '
                  'real_time_factor of the wall clock, waiting for nobody; lockstep = the clock '
                  'advances only as far as every lockstep participant allows (/lockstep/'
                  'progress), never faster than real_time_factor (0: as fast as they allow)',
                  choices=PACINGS, read_only=True),
    ParameterSpec('lockstep_participants', STRING_ARRAY, [], '', 'with pacing lockstep: the '
                  'fully qualified node names the clock waits for from the start (each one '
                  'that reports is waited for too)', read_only=True),
    ParameterSpec('chunk_duration', DOUBLE, 0.005, 's', 'longest simulated time advanced '
                  'between callbacks; as fast as possible runs advance exactly this much at a '
                  'time', range=(1e-4, 1.0), read_only=True),
    ParameterSpec('end_time', DOUBLE, 0.0, 's', 'with publish_clock: pause when simulated time '
                  'reaches it; 0 = never', range=(0.0, 1e7)),
    ParameterSpec('start_paused', BOOL, False, '', 'with publish_clock: start paused (resume '
                  'with ~/pause false), so schedules can be queued first', read_only=True),
    ParameterSpec('x0', DOUBLE, 0.0, 'm', 'initial housing position; also where ~/reset puts '
                  'it', range=(-100.0, 100.0)),
    ParameterSpec('x_dot0', DOUBLE, 0.0, 'm/s', 'initial housing velocity', range=(-10.0, 10.0)),
    ParameterSpec('xi0', DOUBLE, 0.0, 'm', 'initial core offset from the unstrained spring',
                  range=(-1.0, 1.0)),
    ParameterSpec('xi_dot0', DOUBLE, 0.0, 'm/s', 'initial core rate', range=(-10.0, 10.0)),
    ParameterSpec('frame_id', STRING, 'rail', '', 'frame_id of the state and tracking headers '
                  '(the rail, inertial)', read_only=True),
    *model_specs(read_only=False, note='at run time an environment change, applied from the '
                 'next integration step'),
))


def model_defaults(model_file: str) -> dict[str, float]:
    """The model.* defaults: the model file's values, Table 1 without one (ValueError naming
    the file and the field for a bad file)."""
    base = load_model_file(model_file) if model_file else ModelParams()
    return {MODEL_PREFIX + name: getattr(base, name) for name in FIELDS}


def model_override_note(model_file: str, values: Mapping[str, Any]) -> str:
    """The log line about a model file: which model.* values were given over the file's."""
    if not model_file:
        return ''
    from_file = model_defaults(model_file)
    overridden = [f'{name} = {values[name]!r} (file: {value!r})'
                  for name, value in from_file.items() if values[name] != value]
    return f'model from {model_file}' + (
        '; given explicitly, overriding the file: ' + ', '.join(overridden) if overridden else '')


def model_params(values: Mapping[str, Any]) -> ModelParams:
    return ModelParams(**{name: values[MODEL_PREFIX + name] for name in FIELDS})


def supply_settings(values: Mapping[str, Any]) -> SupplySettings:
    return SupplySettings(**{name: values[name] for name in SUPPLY_FIELDS})


def tracking_settings(values: Mapping[str, Any]) -> TrackingSettings:
    return TrackingSettings(housing_marker_offset=values['housing_marker_offset'],
                            core_marker_offset=values['core_marker_offset'],
                            noise=values['tracking_noise'])


def initial_state(values: Mapping[str, Any]) -> CapsuleState:
    x_dot = values['x_dot0']
    return CapsuleState(x=values['x0'], x_dot=x_dot, xi=values['xi0'], xi_dot=values['xi_dot0'],
                        slip=int(np.sign(x_dot)))


def wall_clock_conflict(values: Mapping[str, Any], following: bool = False) -> str:
    """Why these parameters cannot run without a clock of our own (publish_clock false: the
    wall clock, or `following` another's /clock), or ''."""
    ignored = [name for name, idle in SIMULATED_TIME_ONLY.items() if values[name] != idle]
    if not ignored:
        return ''
    if following:
        return (f'{", ".join(ignored)} belong to the clock owner (the sim_node with publish_clock '
                'true); a simulator following /clock (use_sim_time true, publish_clock false) has '
                'none of its own')
    return (f'{", ".join(ignored)} apply only with publish_clock true (simulated time); on the '
            'wall clock leave real_time_factor 1.0, end_time 0.0, start_paused false, pacing '
            'wall and lockstep_participants empty')


def runtime_change_problem(values: Mapping[str, Any], changed: set[str],
                           publish_clock: bool) -> str:
    """Why the run-time change to `values` (the names `changed`) is refused: the settings'
    own checks, or a simulated-time parameter on the wall clock; '' when it is allowed."""
    try:
        model_params(values)
        supply_settings(values)
        tracking_settings(values)
        initial_state(values)
    except ValueError as error:
        return str(error)
    simulated_only = changed & set(SIMULATED_TIME_ONLY)
    if not publish_clock and simulated_only:
        return (wall_clock_conflict(values) or f'{", ".join(sorted(simulated_only))} apply only '
                'with publish_clock true (simulated time)')
    return ''
