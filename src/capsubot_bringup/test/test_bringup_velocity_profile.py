"""Velocity profiles of `capsubot drive`."""
import pytest

from capsubot_bringup.velocity_profile import Stretch, parse_profile, profile_duration, velocity_at


def test_parse_the_documented_example():
    stretches = parse_profile('+0.02:10,0:3,-0.02:10')
    assert stretches == [Stretch(0.02, 10.0), Stretch(0.0, 3.0), Stretch(-0.02, 10.0)]
    assert profile_duration(stretches) == 23.0


def test_velocity_at_follows_the_stretches_and_ends():
    stretches = parse_profile('0.01:2,-0.01:1')
    assert velocity_at(stretches, 0.0) == 0.01
    assert velocity_at(stretches, 1.999) == 0.01
    assert velocity_at(stretches, 2.0) == -0.01
    assert velocity_at(stretches, 3.0) is None


@pytest.mark.parametrize('text, message', [
    ('0.02', 'VELOCITY:SECONDS'),
    ('fast:3', 'numbers'),
    ('0.02:0', 'duration must be > 0'),
    ('0.02:-1', 'duration must be > 0'),
    ('nan:2', 'finite'),
    ('0.01:1,0.02', 'stretch 2'),
])
def test_bad_profiles_name_the_stretch_and_the_rule(text, message):
    with pytest.raises(ValueError, match=message):
        parse_profile(text)
