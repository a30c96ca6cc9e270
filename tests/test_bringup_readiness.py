"""`capsubot up` is ready only when every node is usable: a controller whose map was built for
other model parameters fails the start with the reason."""
import subprocess

import pytest

from support.processes import NodeProcess, wait_for

pytestmark = pytest.mark.e2e


def test_a_controller_without_a_usable_map_fails_the_start(tmp_path):
    other = tmp_path / 'other.yaml'
    other.write_text('model:\n  F0: 1.38\n')
    built = subprocess.run(['capsubot', 'map', 'build', '--model', str(other), '--period-min', '0.05',
                            '--period-max', '0.06', '--out', str(tmp_path / 'other.npz'), '--no-progress'],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    up = NodeProcess(['capsubot', 'up', '--map', str(tmp_path / 'other.npz')], tmp_path / 'up.log')
    with up:
        wait_for(lambda: up.returncode is not None, 180, what='capsubot up to give up')
    text = up.output()
    assert up.returncode == 1, text[-3000:]
    assert 'controller_node is not usable: no usable map' in text and 'model parameter F0' in text, text[-3000:]
    assert 'suite ready' not in text and 'kept up with its clock' not in text
    assert 'driver_node reports the output off' in text, 'stopped the safe way'
