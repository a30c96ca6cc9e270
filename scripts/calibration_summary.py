"""The figures of a calibration recipe run (scripts/calibration_recipe.sh), as JSON on stdout.

Reads, in the run's directory: prototype.yaml (the robot the simulator played), robot.yaml
(the model `capsubot identify --out` wrote, with its identification section),
drive_analysis/report.json (what `capsubot analyze drive` wrote) and steps.tsv (each command
and its wall time). Writes: the identified parameters against the
prototype's true ones, the drive's commanded against achieved velocity, what Table 1 would
have predicted at the points driven, and the wall time of each step.

    python scripts/calibration_summary.py RUN_DIR > RUN_DIR/summary.json
"""
from __future__ import annotations

import json
import os
import pathlib
import platform
import sys

import yaml

from capsubot_sim.model import ModelParams, load_model_file, steady_state_grid


def summary(run: pathlib.Path) -> dict:
    prototype = load_model_file(run / 'prototype.yaml')
    identified = yaml.safe_load((run / 'robot.yaml').read_text())['identification']
    analysis = json.loads((run / 'drive_analysis' / 'report.json').read_text())
    parameters = {}
    for name in identified['fitted']:
        value = None if name in identified['not_identifiable'] else identified['values'][name]
        true = getattr(prototype, name)
        parameters[name] = {'identified': value, 'ci95': identified['ci95'][name], 'prototype': true,
                            'table1': getattr(ModelParams(), name),
                            'relative_error': None if value is None else (value - true) / true}
    drive = []
    for row in analysis['stretches']:
        if row['commanded_m_s'] in (None, 0.0) or row['velocity_m_s'] is None:
            continue
        if row['period_s'] is None:
            raise SystemExit(f"drive stretch {row['stretch']} ran no single PWM point: {row['flags']}")
        grid = steady_state_grid(ModelParams(), [row['period_s']], [row['duty']], amplitude=row['amplitude_V'])
        table1 = float(grid.velocity[0])
        drive.append({'stretch': row['stretch'], 'commanded_m_s': row['commanded_m_s'],
                      'achieved_m_s': row['velocity_m_s'], 'relative_error': row['relative_error'],
                      'period_s': row['period_s'], 'duty': row['duty'],
                      'table1_predicts_m_s': table1,
                      'table1_relative_error': (table1 - row['velocity_m_s']) / row['velocity_m_s']})
    steps = []
    for line in (run / 'steps.tsv').read_text().splitlines():
        command, seconds = line.rsplit('\t', 1)
        steps.append({'command': command, 'wall_s': int(seconds)})
    return {
        'benchmark': 'calibration_recipe',
        'machine': {'python': platform.python_version(), 'cpus': os.cpu_count(),
                    'load_average_1min': os.getloadavg()[0]},
        'parameters': parameters, 'points': identified['points'],
        'residual_rms_mps': identified['residual_rms_mps'],
        'damaged_stretches': analysis['damaged_stretches'], 'drive': drive, 'steps': steps,
    }


if __name__ == '__main__':
    print(json.dumps(summary(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else '.')), indent=2))
