"""Two robots on one ROS domain (issue 13): `capsubot up --robots FILE --sim-time` starts
`capsubot up --namespace /a --sim-time ...` (the clock owner) and, once it is ready,
`capsubot up --namespace /b --sim-time --follow-clock ...`; each robot is driven at its own
command and each bag (read with rosbags) holds only its own robot's topics and the global
ones."""
import signal

import pytest

from support.bags.reading import commanded_stretches, housing_velocity, read_bag
from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e

SPEED = 0.010        # m/s: +10 mm/s for /a, -10 mm/s for /b
STRETCH = 8.0        # s of simulated time driven
SETTLE = 3.0         # s left out at the start of the stretch
RTF = 1.0            # two suites share 2 cores: real time leaves every node room
GLOBAL = {'/clock', '/diagnostics', '/rosout', '/parameter_events'}


def test_two_suites_in_namespaces_each_follow_their_own_command_and_record_their_own_robot(tmp_path):
    robots = tmp_path / 'robots.yaml'
    robots.write_text('robots:\n  - {namespace: /a, record: bag_a}\n  - {namespace: /b, record: bag_b}\n')
    up = NodeProcess(['capsubot', 'up', '--robots', str(robots), '--sim-time',
                      '--real-time-factor', str(RTF)], tmp_path / 'up.log')
    velocities = {'/a': SPEED, '/b': -SPEED}
    with up:
        wait_for(lambda: '2 robots ready' in up.output() or up.returncode is not None, 240,
                 what='capsubot up --robots ready')
        assert up.returncode is None, up.output()[-3000:]
        drives = {ns: NodeProcess(['capsubot', 'drive', '--namespace', ns, '--sim-time',
                                   f'--profile={velocities[ns]:+}:{STRETCH}',
                                   '--wait-for', 'controller_node', '--wait-for', 'recorder'],
                                  tmp_path / f'drive{ns.replace("/", "_")}.log').start()
                  for ns in velocities}
        for drive in drives.values():
            assert drive.wait(timeout=120) == 0, drive.output()
        assert up.stop(signal.SIGINT, timeout=120) == 0, up.output()[-3000:]
    lines = up.output().splitlines()
    assert [line for line in lines if line.startswith('[b] [sim_node]') and 'following /clock' in line]
    assert not [line for line in lines if line.startswith('[a] [sim_node]') and 'following' in line]

    for ns, velocity in velocities.items():
        other = '/b' if ns == '/a' else '/a'
        messages = read_bag(tmp_path / f'bag_{ns[1:]}')
        topics = set(messages)
        foreign = {t for t in topics if not t.startswith(ns + '/') and t not in GLOBAL}
        assert not foreign, f'{ns} bag holds {foreign}'
        assert not any(t.startswith(other + '/') for t in topics)
        assert {f'{ns}/cmd_vel', f'{ns}/capsubot/tracking', f'{ns}/capsubot/schedule',
                f'{ns}/capsubot/supply_state', '/clock'} <= topics, sorted(topics)
        status = f'{ns}/capsubot/controller_status'
        [(start, end, commanded)] = [s for s in commanded_stretches(messages, status)
                                     if s[2] != 0.0 and s[1] - s[0] > STRETCH / 2]
        assert commanded == velocity
        achieved = housing_velocity(messages, start + SETTLE, end, topic=f'{ns}/capsubot/tracking')
        print(f'{ns}: commanded {velocity:+.4f} m/s, achieved {achieved:+.5f} m/s '
              f'({100 * (achieved - velocity) / velocity:+.2f} %)')
        assert achieved == pytest.approx(velocity, rel=0.03)
        final_supply = messages[f'{ns}/capsubot/supply_state'][-1][1]
        assert not final_supply.output_enabled, final_supply
