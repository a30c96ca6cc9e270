"""capsubot_bringup/config/driver.yaml lists every driver_node parameter with the node's own default."""
import pathlib

import yaml

from capsubot_driver.driver_parameters import PARAMETERS

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'src' / 'capsubot_bringup' / 'config' / 'driver.yaml'


def test_config_file_matches_the_declared_parameters_and_defaults():
    values = yaml.safe_load(CONFIG.read_text())['/**/driver_node']['ros__parameters']
    assert set(values) == set(PARAMETERS.names)
    for spec in PARAMETERS:
        assert values[spec.name] == spec.default and type(values[spec.name]) is type(spec.default), \
            spec.name
        assert spec.problem(values[spec.name]) == '', spec.name


def test_every_parameter_has_a_description_and_numbers_a_range():
    for spec in PARAMETERS:
        assert spec.description, spec.name
        if spec.is_number:
            low, high = spec.range
            assert low <= spec.default <= high, spec.name


def test_every_duration_is_a_double_in_seconds():
    for name in ('command_timeout', 'schedule_lead_time', 'instrument_watchdog_delay',
                 'reconnect_initial_backoff', 'reconnect_max_backoff', 'visa_timeout',
                 'supervision_deadline',
                 'visa_open_timeout', 'query_delay', 'step', 'min_period', 'max_period'):
        assert PARAMETERS[name].type == 'double' and PARAMETERS[name].unit == 's', name


def test_default_timings_fit_the_instrument_watchdog():
    from capsubot_driver.core import watchdog_timing_problem
    value = PARAMETERS.defaults()
    assert watchdog_timing_problem(value['instrument_watchdog_delay'], 1.0 / value['readback_rate'],
                                   value['supervision_deadline'], value['query_delay']) == ''
    assert value['instrument_watchdog_delay'] > 0 and not value['unsafe_disable_instrument_watchdog']
