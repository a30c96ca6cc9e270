"""The calibration recipe of docs/calibration.md is a script that runs end to end, and the page
shows that script's commands and the figures of a run of it (scripts/generate_calibration_docs.py)."""
from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import signal
import subprocess

import pytest

from support.processes import NodeProcess

ROOT = pathlib.Path(__file__).resolve().parents[1]
RECIPE_TIMEOUT_S = 280.0  # under pytest's 300 s, so a run that hangs fails with its own output


def _run_recipe(out: pathlib.Path) -> tuple[int | None, str]:
    """The recipe's exit code (None when it ran past RECIPE_TIMEOUT_S) and its output. Whatever
    ends the test, its suite is stopped (SIGTERM: the script's trap stops `capsubot up`), then its
    process group, a session of its own, killed."""
    recipe = NodeProcess([ROOT / 'scripts' / 'calibration_recipe.sh', out], out.parent / 'recipe.log').start()
    try:
        return recipe.wait(timeout=RECIPE_TIMEOUT_S), recipe.output()
    except subprocess.TimeoutExpired:
        return None, recipe.output() + f'\n(timed out after {RECIPE_TIMEOUT_S:g} s)'
    finally:
        recipe.stop(signal.SIGTERM, timeout=15)
        try:
            os.killpg(recipe.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _generator():
    spec = importlib.util.spec_from_file_location('generate_calibration_docs',
                                                  ROOT / 'scripts' / 'generate_calibration_docs.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_page_shows_the_scripts_commands_and_the_stored_run():
    generator = _generator()
    script = generator.SCRIPT.read_text(encoding='utf-8')
    results = json.loads(generator.RESULTS.read_text(encoding='utf-8'))
    text = generator.PAGE.read_text(encoding='utf-8')
    assert generator.page(text, generator.render(script, results)) == text, (
        'docs/calibration.md is not what scripts/generate_calibration_docs.py writes')
    commands = generator.recipe_commands(script)
    assert [c.split()[:2] for c in commands if c.startswith('capsubot')] == [
        ['capsubot', 'up'], ['capsubot', 'sweep'], ['capsubot', 'sweep'], ['capsubot', 'identify'],
        ['capsubot', 'map'], ['capsubot', 'up'], ['capsubot', 'drive'], ['capsubot', 'analyze']]
    assert [s['command'] for s in results['steps']] == [c for c in commands if c.startswith('capsubot')
                                                       and not c.startswith('capsubot up')], (
        'the stored run ran the commands the script has now')


@pytest.mark.e2e
def test_the_recipe_identifies_the_prototype_and_drives_it_as_the_page_says(tmp_path):
    code, output = _run_recipe(tmp_path / 'run')
    assert code == 0, output[-6000:]
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    documented = json.loads(_generator().RESULTS.read_text(encoding='utf-8'))
    assert summary['damaged_stretches'] == []
    for name, parameter in summary['parameters'].items():
        assert parameter['identified'] is not None, f'{name} not identified'
        assert abs(parameter['relative_error']) < 0.01, (name, parameter)
        assert parameter['identified'] == pytest.approx(documented['parameters'][name]['identified'], rel=0.01)
    assert [d['commanded_m_s'] for d in summary['drive']] == [d['commanded_m_s'] for d in documented['drive']]
    for drive, page in zip(summary['drive'], documented['drive'], strict=True):
        assert abs(drive['relative_error']) < 0.03, drive
        assert drive['achieved_m_s'] == pytest.approx(page['achieved_m_s'], rel=0.02)
        assert abs(drive['table1_relative_error']) > 0.1, 'Table 1 would not drive this prototype'
