"""sim_node's parameter table and rules, and its diagnostic status, without ROS."""
import numpy as np
import pytest

from capsubot_sim.model import ModelParams, save_model_file
from capsubot_sim.model.params import FIELDS
from capsubot_sim.sim_parameters import (
    PARAMETERS,
    initial_state,
    model_defaults,
    model_override_note,
    model_params,
    runtime_change_problem,
    wall_clock_conflict,
)
from capsubot_sim.sim_status import PROBLEM_HOLD_NS, SimulatorStatus

VALUES = PARAMETERS.defaults()
S = 1_000_000_000


def test_the_model_parameters_are_table_1_by_default_and_the_files_otherwise(tmp_path):
    assert [name for name in PARAMETERS.names if name.startswith('model.')] == [
        f'model.{name}' for name in FIELDS]
    assert model_params(VALUES) == ModelParams()
    path = save_model_file(tmp_path / 'robot.yaml', ModelParams(mu=0.31, F0=1.4))
    defaults = model_defaults(str(path))
    assert defaults['model.mu'] == 0.31 and defaults['model.M'] == ModelParams().M
    given = {**defaults, 'model.F0': 1.5}
    assert model_override_note(str(path), given) == (
        f'model from {path}; given explicitly, overriding the file: model.F0 = 1.5 (file: 1.4)')
    assert model_override_note('', given) == ''
    bad = tmp_path / 'bad.yaml'
    bad.write_text('model:\n  mu: -0.2\n')
    with pytest.raises(ValueError, match='model.mu must be finite and >= 0'):
        model_defaults(str(bad))


def test_simulated_time_parameters_belong_to_the_clock_owner():
    assert wall_clock_conflict(VALUES) == ''
    assert wall_clock_conflict({**VALUES, 'end_time': 5.0}).startswith(
        'end_time apply only with publish_clock true')
    assert 'belong to the clock owner' in wall_clock_conflict({**VALUES, 'start_paused': True},
                                                            following=True)


def test_run_time_changes_are_checked_by_the_settings_they_make():
    assert runtime_change_problem({**VALUES, 'max_voltage': 12.0}, {'max_voltage'}, False) == ''
    assert 'end_time apply only' in runtime_change_problem({**VALUES, 'end_time': 3.0},
                                                           {'end_time'}, False)
    assert runtime_change_problem({**VALUES, 'end_time': 3.0}, {'end_time'}, True) == ''
    assert 'force_exponent' in runtime_change_problem(
        {**VALUES, 'model.force_exponent': 0.0}, {'model.force_exponent'}, True)
    assert initial_state({**VALUES, 'x_dot0': -0.1}).slip == -1


def test_a_rejected_or_late_schedule_is_a_warning_for_a_while():
    status = SimulatorStatus(wall_ns=0, sim_ns=0)
    status.accepted('', 1)
    level, message, values = status.report(S, S, idle=False, values={'mode': 'real_time'})
    assert (level, message) == ('ok', 'running') and values['accepted'] == '1'
    assert values['real_time_factor_achieved'] == '1.000' and values['mode'] == 'real_time'
    status.rejected('schedule 3 rejected: step', 2 * S)
    status.accepted('schedule 4 late: started 0.1 s after its time', 2 * S)
    level, message, values = status.report(3 * S, 3 * S, idle=False, values={})
    assert (level, message) == ('warn', 'schedule 4 late: started 0.1 s after its time')
    assert (values['accepted'], values['late'], values['rejected']) == ('2', '1', '1')
    assert values['last_rejection'] == 'schedule 3 rejected: step'
    level, message, _ = status.report(2 * S + PROBLEM_HOLD_NS, 3 * S, idle=True, values={})
    assert (level, message) == ('ok', 'paused')


def test_the_lateness_of_the_states_is_summarised_once_per_report():
    status = SimulatorStatus(wall_ns=0, sim_ns=0)
    status.add_lateness(np.array([1_000_000, 2_000_000]))
    status.add_lateness(np.array([3_000_000]))
    _, _, values = status.report(1, 1, idle=False, values={})
    assert values['state_lateness_p50_ms'] == '2.0000'
    assert values['state_lateness_max_ms'] == '3.0000'
    _, _, values = status.report(2, 2, idle=False, values={})
    assert values['state_lateness_max_ms'] == ''
