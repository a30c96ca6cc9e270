"""Two robots on one ROS domain (issue 13): `capsubot up --namespace /a` owns the simulated
clock, `capsubot up --namespace /b --follow-clock` follows it; each is driven at its own
command and each bag (read with rosbags) holds only its own robot's topics and the global
ones."""
import signal

import pytest

from support.bag_reading import commanded_stretches, housing_velocity, read_bag
from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e

SPEED = 0.010        # m/s: +10 mm/s for /a, -10 mm/s for /b
STRETCH = 8.0        # s of simulated time driven
SETTLE = 3.0         # s left out at the start of the stretch
RTF = 1.0            # two suites share 2 cores: real time leaves every node room
GLOBAL = {'/clock', '/diagnostics', '/rosout', '/parameter_events'}


def _up(tmp_path, namespace: str, *extra) -> NodeProcess:
    bag = tmp_path / f'bag{namespace.replace("/", "_")}'
    return NodeProcess(['capsubot', 'up', '--namespace', namespace, '--sim-time',
                        '--real-time-factor', str(RTF), '--record', str(bag), *extra],
                       tmp_path / f'up{namespace.replace("/", "_")}.log')


def _ready(up: NodeProcess) -> None:
    wait_for(lambda: 'suite ready' in up.output() or up.returncode is not None, 150,
             what='capsubot up ready')
    assert up.returncode is None, up.output()[-3000:]


def test_two_suites_in_namespaces_each_follow_their_own_command_and_record_their_own_robot(tmp_path):
    suites = {'/a': _up(tmp_path, '/a'), '/b': _up(tmp_path, '/b', '--follow-clock')}
    velocities = {'/a': SPEED, '/b': -SPEED}
    try:
        suites['/a'].start()
        _ready(suites['/a'])
        suites['/b'].start()
        _ready(suites['/b'])
        drives = {ns: NodeProcess(['capsubot', 'drive', '--namespace', ns, '--sim-time',
                                   f'--profile={velocities[ns]:+}:{STRETCH}',
                                   '--wait-for', 'controller_node', '--wait-for', 'recorder'],
                                  tmp_path / f'drive{ns.replace("/", "_")}.log').start()
                  for ns in suites}
        for ns, drive in drives.items():
            assert drive.wait(timeout=120) == 0, drive.output()
        # The follower first: the clock owner's time must run while /b stops.
        for ns in ('/b', '/a'):
            assert suites[ns].stop(signal.SIGINT, timeout=60) == 0, suites[ns].output()[-3000:]
    finally:
        for up in suites.values():
            up.stop(signal.SIGINT, timeout=30)
    assert 'publishes /clock' not in suites['/b'].output()

    for ns, velocity in velocities.items():
        other = '/b' if ns == '/a' else '/a'
        messages = read_bag(tmp_path / f'bag_{ns[1:]}')
        topics = set(messages)
        foreign = {t for t in topics if not t.startswith(ns + '/') and t not in GLOBAL}
        assert not foreign, f'{ns} bag holds {foreign}'
        assert not any(t.startswith(other + '/') for t in topics)
        assert {f'{ns}/cmd_vel', f'{ns}/capsubot/tracking', f'{ns}/capsubot/schedule',
                f'{ns}/capsubot/supply_state', '/clock'} <= topics, sorted(topics)
        [(start, end, commanded)] = [s for s in commanded_stretches(messages, f'{ns}/cmd_vel')
                                     if s[2] != 0.0 and s[1] - s[0] > STRETCH / 2]
        assert commanded == velocity
        achieved = housing_velocity(messages, start + SETTLE, end, topic=f'{ns}/capsubot/tracking')
        print(f'{ns}: commanded {velocity:+.4f} m/s, achieved {achieved:+.5f} m/s '
              f'({100 * (achieved - velocity) / velocity:+.2f} %)')
        assert achieved == pytest.approx(velocity, rel=0.03)
        final_supply = messages[f'{ns}/capsubot/supply_state'][-1][1]
        assert not final_supply.output_enabled, final_supply
