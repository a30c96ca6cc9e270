"""`capsubot demo` (the README's `make demo`) runs green with a short profile, in lockstep
(`--real-time-factor max`: the result does not depend on how busy the machine is)."""
import json

import pytest

from support.processes import NodeProcess

pytestmark = pytest.mark.e2e


def test_demo_runs_and_reports_each_stretch(tmp_path):
    out = tmp_path / 'demo'
    demo = NodeProcess(['capsubot', 'demo', '--profile', '+0.012:7,0:2,-0.012:7',
                        '--out', str(out), '--settle', '2', '--real-time-factor', 'max'],
                       tmp_path / 'demo.log')
    with demo:
        assert demo.wait(timeout=300) == 0, demo.output()[-3000:]
    text = demo.output()
    assert (out / 'bag' / 'metadata.yaml').exists()
    assert 'demo: bag' in text and 'tracking.png' in text
    report = json.loads((out / 'tracking.json').read_text())
    rows = report['rows']
    commanded = [row['commanded_m_s'] for row in rows]
    assert commanded[:3] == [0.012, 0.0, -0.012]
    for row in rows[:3]:
        if row['commanded_m_s'] != 0.0:
            assert row['velocity_m_s'] == pytest.approx(row['commanded_m_s'], rel=0.05)
    assert (out / 'tracking.png').stat().st_size > 10_000
