"""capsubot_bringup/config/driver.yaml lists every driver_node parameter with the node's own default."""
import pathlib

import yaml

from capsubot_driver.driver_node import PARAMETERS

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'src' / 'capsubot_bringup' / 'config' / 'driver.yaml'


def test_config_file_matches_the_declared_parameters_and_defaults():
    values = yaml.safe_load(CONFIG.read_text())['/**/driver_node']['ros__parameters']
    assert set(values) == set(PARAMETERS)
    for name, (default, *_rest) in PARAMETERS.items():
        assert values[name] == default and type(values[name]) is type(default), name


def test_every_parameter_has_a_description_and_numbers_a_range():
    for name, (default, description, value_range, _read_only) in PARAMETERS.items():
        assert description, name
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            low, high = value_range
            assert low <= default <= high, name


def test_every_duration_is_a_double_in_seconds():
    for name in ('command_timeout', 'schedule_lead_time', 'instrument_watchdog_delay',
                 'reconnect_initial_backoff', 'reconnect_max_backoff', 'visa_timeout',
                 'visa_open_timeout', 'query_delay', 'step', 'min_period', 'max_period'):
        assert type(PARAMETERS[name][0]) is float, name


def test_default_timings_fit_the_instrument_watchdog():
    from capsubot_driver.core import watchdog_timing_problem
    value = {name: spec[0] for name, spec in PARAMETERS.items()}
    assert watchdog_timing_problem(value['instrument_watchdog_delay'], 1.0 / value['readback_rate'],
                                   value['visa_timeout'], value['query_delay']) == ''
    assert value['instrument_watchdog_delay'] > 0 and not value['unsafe_disable_instrument_watchdog']
