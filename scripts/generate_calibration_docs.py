"""Write the recipe section of docs/calibration.md from the script that runs it and the figures
of a run, so neither the documented commands nor the quoted figures can drift.

The commands come from scripts/calibration_recipe.sh (its `start_suite`, `run` and
`stop_suite` lines and the prototype it writes), the figures from
bench/results/calibration_recipe.json (the summary.json of a run of that script). With
--from RUN/summary.json that summary is stored there first. tests/test_calibration_recipe.py
checks that the page is what this writes.

    python scripts/generate_calibration_docs.py [--from calibration_output/summary.json]
"""
from __future__ import annotations

import argparse
import json
import pathlib
import re
import shutil

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'calibration_recipe.sh'
RESULTS = ROOT / 'bench' / 'results' / 'calibration_recipe.json'
PAGE = ROOT / 'docs' / 'calibration.md'
BEGIN = ('<!-- BEGIN calibration recipe: written by scripts/generate_calibration_docs.py from '
         'scripts/calibration_recipe.sh and bench/results/calibration_recipe.json; do not edit -->')
END = '<!-- END calibration recipe -->'


def _logical_lines(text: str) -> list[str]:
    """The script's lines with backslash continuations joined."""
    lines: list[str] = []
    pending = ''
    for line in text.splitlines():
        if line.endswith('\\'):
            pending += line[:-1].rstrip() + ' '
            continue
        lines.append(pending + line.strip() if pending else line)
        pending = ''
    return lines


def prototype_file(script: str) -> str:
    """The model file the script writes for the simulated prototype."""
    match = re.search(r"cat > prototype\.yaml << 'EOF'\n(.*?)\nEOF", script, re.S)
    if not match:
        raise ValueError(f'{SCRIPT} writes no prototype.yaml')
    return match.group(1)


def recipe_commands(script: str) -> list[str]:
    """The recipe as a user types it: the step comments and the commands of the script."""
    commands = []
    body = script.split('\nEOF\n', 1)[1]
    for line in _logical_lines(body):
        if re.match(r'# \d+\. ', line):
            commands.append(line)
        elif line.startswith('start_suite '):
            commands.append(line.split(' ', 2)[2] + '   # terminal 1: wait for "suite ready"')
        elif line.startswith('run '):
            commands.append(line[len('run '):])
        elif line == 'stop_suite':
            commands.append('# Ctrl-C in terminal 1: the output goes off, the bag is closed')
    return commands


def _percent(value) -> str:
    return 'not identified' if value is None else f'{100 * value:+.3g} %'


def render(script: str, results: dict) -> str:
    """The generated section: the prototype, the commands and the figures of the run."""
    machine = results['machine']
    parameters = [
        f"| {name} | {p['table1']:g} | {p['prototype']:g} | "
        + ('not identified' if p['identified'] is None else
           f"{p['identified']:.5g} [{p['ci95'][0]:.5g}, {p['ci95'][1]:.5g}]")
        + f" | {_percent(p['relative_error'])} |"
        for name, p in results['parameters'].items()]
    drive = [f"| {d['commanded_m_s']:+g} | {d['achieved_m_s']:+.5f} | {_percent(d['relative_error'])} | "
             f"T {d['period_s']:g} s, tau {d['duty']:.4g} | {d['table1_predicts_m_s']:+.5f} | "
             f"{_percent(d['table1_relative_error'])} |" for d in results['drive']]
    steps = [f"| `{s['command']}` | {s['wall_s']} |" for s in results['steps']]
    return '\n'.join([
        BEGIN,
        'The prototype, here a model file the simulator plays (`prototype.yaml`):',
        '', '```yaml', prototype_file(script), '```', '',
        '```bash', *recipe_commands(script), '```', '',
        f"What that run measured (`scripts/calibration_recipe.sh`, {machine['cpus']} CPUs, load average "
        f"{machine['load_average_1min']:.1f}), from {results['points']} points, residual RMS "
        f"{results['residual_rms_mps']:.3g} m/s:", '',
        '| parameter | Table 1 | prototype | identified [95 % interval] | error |', '|---|---|---|---|---|',
        *parameters, '',
        'Driving the prototype by the identified map (velocity x_t / t after 3 s of each stretch), and what '
        'Table 1 predicts at the PWM point driven:', '',
        '| commanded (m/s) | achieved (m/s) | error | PWM point | Table 1 predicts (m/s) | Table 1 error |',
        '|---|---|---|---|---|---|', *drive, '',
        'Wall time of each step:', '', '| command | s |', '|---|---|', *steps,
        END])


def page(text: str, section: str) -> str:
    """The page with its generated section replaced."""
    if BEGIN not in text or END not in text:
        raise ValueError(f'{PAGE} has no generated recipe section ({END})')
    head, rest = text.split(BEGIN, 1)
    return head + section + rest.split(END, 1)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--from', dest='summary', default=None, metavar='SUMMARY.json',
                        help='store this run summary as bench/results/calibration_recipe.json first')
    args = parser.parse_args()
    if args.summary:
        shutil.copyfile(args.summary, RESULTS)
    section = render(SCRIPT.read_text(encoding='utf-8'), json.loads(RESULTS.read_text(encoding='utf-8')))
    PAGE.write_text(page(PAGE.read_text(encoding='utf-8'), section), encoding='utf-8')
    print(f'wrote {PAGE}')


if __name__ == '__main__':
    main()
