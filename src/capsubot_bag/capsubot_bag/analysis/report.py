"""The whole analysis of a bag: stretches, sweeps with their fits, the recording's completeness; the
files it writes (CSV, markdown, JSON, PNG) and its summary text."""
from __future__ import annotations

import json
import math
import pathlib
from typing import Any

from capsubot_common import names

from .health import health_text, recording_health
from .loading import SCHEDULE_TOPIC, TRACKING_TOPIC, load_recording
from .plots import plot_sweep, plot_timeline
from .stretches import split_stretches
from .sweeps import MIN_FIT_POINTS, Eq15Fit, Sweep, central_symmetry, find_sweeps, fit_eq15, model_curve, sign_changes
from .tables import csv_text, json_safe, markdown_table, table3


def analyze_sweep(sweep: Sweep, model: bool = True, params=None, fit: bool = True) -> dict:
    """Numbers of one sweep: points, eq. (15) fit and symmetry (duty sweeps; not with `fit`
    false), sign changes, the model curve; with the fit's A and the period in the paper's
    units when the model parameters are known."""
    result: dict[str, Any] = {
        'kind': sweep.kind, 'label': sweep.label, 'fixed': sweep.fixed, 'amplitude_V': sweep.amplitude,
        'points': [{'x': float(x), 'velocity_m_s': float(v), 'uncertainty_m_s': float(u)}
                   for x, v, u in zip(sweep.x, sweep.velocity, sweep.uncertainty, strict=True)],
        'sign_changes': sign_changes(sweep.x, sweep.velocity),
        'fit': None, 'symmetry': None, 'model': None,
    }
    curve = model_curve(sweep, params=params) if model else None
    result['model'] = curve
    if fit and sweep.kind == 'duty' and len(sweep.x) >= MIN_FIT_POINTS:
        fitted = fit_eq15(sweep.x, sweep.velocity)
        result['fit'] = fitted.as_dict()
        result['symmetry'] = central_symmetry(fitted, sweep.x, sweep.velocity)
        if curve is not None:
            result['fit']['A_dimensionless'] = fitted.amplitude / curve['velocity_scale_m_s']
            result['fit']['period_dimensionless'] = sweep.fixed * curve['omega_rad_s']
    return result


def default_output_dir(bag) -> pathlib.Path:
    """<bag>_analysis next to the bag directory (or .mcap file)."""
    bag = pathlib.Path(bag)
    stem = bag.stem if bag.suffix == '.mcap' else bag.name
    return bag.with_name(stem + '_analysis')


def analyze_bag(bag, out_dir=None, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                schedule_topic: str = SCHEDULE_TOPIC, plots: bool = True, model: bool = True,
                params=None, namespace: str = names.ROOT, skip_damaged: bool = False) -> dict:
    """Analyse a bag: stretches (table), sweeps (curves, fits, symmetry); writes
    stretches.csv/.md, table3.md, report.json and PNGs to out_dir; returns the report.

    Damaged stretches (stretches.py) are never measured; while there is one, no sweep is
    fitted (`fits_refused`) unless `skip_damaged`, which fits the sound stretches.
    params: the model of the curves (capsubot_sim.model.ModelParams; Table 1 by default).
    namespace: the robot's (its topics, state and tracking gaps, its recorder's drop report)."""
    recording = load_recording(bag, tracking_topic, schedule_topic, namespace)
    stretches = split_stretches(recording, settle)
    rows = [s.row() for s in stretches]
    damaged = [s for s in stretches if s.damaged]
    refused = bool(damaged) and not skip_damaged
    sweeps = find_sweeps(stretches)
    sweep_results = [analyze_sweep(s, model, params, fit=not refused) for s in sweeps]
    out = pathlib.Path(out_dir) if out_dir is not None else default_output_dir(bag)
    out.mkdir(parents=True, exist_ok=True)
    fits = [(s.fixed, Eq15Fit.from_dict(r['fit'])) for s, r in zip(sweeps, sweep_results, strict=True) if r['fit']]
    files = {'stretches_csv': str(out / 'stretches.csv'), 'stretches_md': str(out / 'stretches.md'),
             'report_json': str(out / 'report.json')}
    (out / 'stretches.csv').write_text(csv_text(rows), encoding='utf-8')
    (out / 'stretches.md').write_text(markdown_table(rows), encoding='utf-8')
    if fits:
        (out / 'table3.md').write_text(table3(fits), encoding='utf-8')
        files['table3_md'] = str(out / 'table3.md')
    if plots:
        plot_timeline(recording, stretches, out / 'timeline.png')
        files['timeline_png'] = str(out / 'timeline.png')
        for index, (sweep, result) in enumerate(zip(sweeps, sweep_results, strict=True)):
            name = f'sweep_{index}_{sweep.kind}.png'
            fit = Eq15Fit.from_dict(result['fit']) if result['fit'] else None
            plot_sweep(sweep, out / name, fit, result['model'])
            files[f'sweep_{index}_png'] = str(out / name)
    report = json_safe({
        'bag': str(bag), 'tracking_topic': tracking_topic, 'schedule_topic': schedule_topic,
        'settle_s': settle, 'samples': int(len(recording.time)),
        'commands': len(recording.commands), 'velocity_topic': recording.velocity_topic,
        'stretches': rows, 'sweeps': sweep_results,
        'damaged_stretches': [{'stretch': s.index, 'start_s': s.start, 'end_s': s.end, 'reason': s.damaged}
                              for s in damaged],
        'fits_refused': refused, 'skip_damaged': skip_damaged,
        'gaps': {topic: [g.as_dict() for g in gaps] for topic, gaps in recording.gaps.items() if gaps},
        'unlocated_losses': recording.unlocated,
        'output_events': [{'time_s': e.time, 'reason': e.reason} for e in recording.output_events],
        'files': files, 'recording': recording_health(
            bag, [names.qualify(t, namespace) for t in (names.STATE, names.TRACKING)], namespace),
    })
    (out / 'report.json').write_text(json.dumps(report, indent=2), encoding='utf-8')
    return report


def summary_text(report: dict) -> str:
    """Human-readable summary of a report: the stretch table and Table 3."""
    rows = [{k: (math.nan if v is None else v) for k, v in row.items()} for row in report['stretches']]
    shown = [key for key in (rows[0] if rows else {})
             if any(not (row[key] == '' or (isinstance(row[key], float) and math.isnan(row[key])))
                    for row in rows)]
    parts = [f'# Analysis of {report["bag"]} (settle {report["settle_s"]} s)\n',
             markdown_table([{key: row[key] for key in shown} for row in rows])]
    for sweep in report['sweeps']:
        parts.append(f'\n## {sweep["label"]}, {sweep["amplitude_V"]:.4g} V\n')
        if sweep['sign_changes']:
            parts.append('V changes sign at ' + ', '.join(f'{x:.5g}' for x in sweep['sign_changes']) + '\n')
        fit = sweep['fit']
        if fit:
            parts.append(table3([(sweep['fixed'], Eq15Fit.from_dict(fit))]))
            symmetry = sweep['symmetry']
            parts.append(f'central symmetry: tau_c - 0.5 = {symmetry["deviation_from_half"]:+.5f} '
                         f'({symmetry["deviation_in_stderr"]:+.2f} std. errors); 0.5 '
                         f'{"is" if symmetry["half_within_ci95"] else "is not"} within the 95 % interval\n')
    parts.append(damage_text(report))
    if report.get('recording'):
        parts.append(health_text(report['recording']))
    for name, path in report['files'].items():
        parts.append(f'{name}: {path}\n')
    return ''.join(parts)


def damage_text(report: dict) -> str:
    """What the recording misses that the stretches depend on (gaps, damaged stretches, and
    whether the fits were refused or left the damaged out), and where the driver's output went
    off without a command."""
    parts = []
    for topic, gaps in report.get('gaps', {}).items():
        for gap in gaps:
            plural = 's' if gap['missing'] > 1 else ''
            parts.append(f'- {topic}: {gap["missing"]} message{plural} missing (number{plural} '
                         f'{gap["numbers"]}) between {gap["after_s"]:.3f} and {gap["before_s"]:.3f} s\n')
    for topic, lost in report.get('unlocated_losses', {}).items():
        parts.append(f'- {topic}: {lost} message(s) lost that no number locates (the recorder counted them)\n')
    for event in report.get('output_events', []):
        parts.append(f'- the driver left its active state (output off) at {event["time_s"]:.3f} s: '
                     f'{event["reason"]}\n')
    damaged = report.get('damaged_stretches', [])
    for stretch in damaged:
        parts.append(f'- stretch {stretch["stretch"]} ({stretch["start_s"]:.3f}-{stretch["end_s"]:.3f} s) '
                     f'is DAMAGED, not measured: {stretch["reason"]}\n')
    if damaged:
        numbers = stretch_numbers(damaged)
        parts.append(f'the sweeps were not fitted across the damaged {numbers}: record again, '
                     'or --skip-damaged to fit without them\n' if report.get('fits_refused') else
                     f'left out the damaged {numbers} (--skip-damaged)\n')
    return ('\n## What the recording misses\n' + ''.join(parts)) if parts else ''


def stretch_numbers(stretches: list[dict]) -> str:
    """'stretch 3' or 'stretches 3, 7' of report entries with a 'stretch' number."""
    numbers = ', '.join(str(s['stretch']) for s in stretches)
    return f'stretch{"es" if len(stretches) > 1 else ""} {numbers}'
