"""Event-driven model of the capsule robot, paper eqs. (1)-(5) and its electromechanical extension, without rclpy.

ModelParams: Table 1 parameters, the coil and force-law parameters, derived
scales. propagate_voltages: motion under a piecewise-constant supply
voltage (any model); propagate / propagate_piecewise: exact motion under a
piecewise-constant solenoid force (closed-form models). steady_state /
steady_state_piecewise / steady_state_grid: the periodic orbit of the
Poincare map and the average velocity V, eq. (6); evaluate / evaluate_grid:
the model's prediction at every point (the steady state, else the long-run
average over whole periods, or infeasible with a reason). load_model_file /
save_model_file: the model file (YAML, `model:` mapping, SI units).
warm_up(): compiles (or loads from numba's cache) every kernel.
"""
from capsubot_sim.model.dynamics import CapsuleState, Samples, propagate, propagate_piecewise, propagate_voltages
from capsubot_sim.model.model_file import ModelFileError, load_model_file, save_model_file
from capsubot_sim.model.params import ModelParams
from capsubot_sim.model.steady import (
    GridResult,
    SteadyState,
    evaluate,
    evaluate_grid,
    pwm_grid,
    steady_state,
    steady_state_grid,
    steady_state_piecewise,
)
from capsubot_sim.model.warm import warm_up

__all__ = [
    'CapsuleState',
    'GridResult',
    'ModelFileError',
    'ModelParams',
    'Samples',
    'SteadyState',
    'evaluate',
    'evaluate_grid',
    'load_model_file',
    'propagate',
    'propagate_piecewise',
    'propagate_voltages',
    'pwm_grid',
    'save_model_file',
    'steady_state',
    'steady_state_grid',
    'steady_state_piecewise',
    'warm_up',
]
