"""Write docs/performance.md from the benchmark results in bench/results/*.json.

Every figure on that page comes from a JSON file a benchmark wrote (`make bench`), so
the page never states more than was measured. `make bench` runs this script after the
benchmarks; tests/test_docs.py fails when the committed page differs from what the JSON
files give. A results file without a section here is an error, so a new benchmark is
documented or the page is not written.

    python scripts/generate_performance_docs.py            # write docs/performance.md
    python scripts/generate_performance_docs.py --check    # exit 1 if it is out of date
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
from collections.abc import Callable
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS_DIR = ROOT / 'bench' / 'results'
OUTPUT = ROOT / 'docs' / 'performance.md'
STEADY_STATE_SPEEDUP_GOAL = 100.0  # bench/bench_steady_state.py's exit status: >= 100x ...
# ... at equal or better accuracy than the solve_ivp baseline.

Row = tuple[str, str, str, str]  # what, figure, goal, met
Section = tuple[list[Row], str]  # summary rows, detail text


class ResultsError(ValueError):
    """A results file lacks what its section needs, or has no section."""


def field(data: dict, path: str) -> Any:
    """data['a']['b'] for path 'a.b'; ResultsError naming the benchmark and the key."""
    value: Any = data
    for key in path.split('.'):
        if not isinstance(value, dict) or key not in value:
            raise ResultsError(f"bench/results/{data.get('benchmark', '?')}.json has no '{path}' "
                               f'(update {pathlib.Path(__file__).name} with the benchmark)')
        value = value[key]
    return value


def met(condition: bool) -> str:
    return 'yes' if condition else '**no**'


def table(headers: list[str], rows: list[list[str]]) -> str:
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return '\n'.join(lines)


def measured_on(data: dict) -> str:
    """The machine the results came from, as each benchmark recorded it."""
    if 'machine' in data:
        machine = data['machine']
        return f"{machine['cpus']} CPUs, load average {machine['load_average_1min']:.1f}"
    loads = field(data, 'load_average_1min')
    return f"{field(data, 'cpu_count')} CPUs, load average {max(loads):.1f}"


def steady_state(data: dict) -> Section:
    summary = field(data, 'summary')
    points = field(data, 'points')
    fast = summary['speedup'] >= STEADY_STATE_SPEEDUP_GOAL
    accurate = (summary['max_abs_dv_model_fine_dimensionless']
                <= summary['max_abs_dv_baseline_fine_dimensionless'])
    rows = [
        (f'steady-state V per (T, tau) point, exact model against scipy solve_ivp, '
         f'{len(points)} points',
         f"{summary['model_time_per_point_s'] * 1e6:.3g} us against "
         f"{summary['baseline_time_per_point_s'] * 1e3:.3g} ms per point: "
         f"**{summary['speedup']:,.0f}x**; largest \\|dV\\| "
         f"{summary['max_abs_dv_model_baseline_mps']:.2g} m/s; error against the fine reference: "
         f"model {summary['max_abs_dv_model_fine_dimensionless']:.2g}, solve_ivp "
         f"{summary['max_abs_dv_baseline_fine_dimensionless']:.2g} (dimensionless)",
         f'>= {STEADY_STATE_SPEEDUP_GOAL:g}x at equal or better accuracy', met(fast and accurate)),
        (f"steady_state_grid over the default map grid ({summary['grid_points']:,} points)",
         f"{summary['grid_time_jobs1_s']:.3g} s (1 job), {summary['grid_time_jobs2_s']:.3g} s "
         f"(2 jobs); converged fraction {summary['grid_converged_fraction']:.4g}", '', ''),
    ]
    detail = '\n\n'.join([
        f"Baseline: {field(data, 'baseline')}. Fine reference: {field(data, 'fine_reference')}.",
        table(['omega T / 2 pi', 'T (s)', 'tau', 'model (us)', 'solve_ivp (ms)', 'speedup',
               'model \\|dV\\| vs fine', 'solve_ivp \\|dV\\| vs fine'],
              [[f"{p['omega_T_2pi']:g}", f"{p['period_s']:.4f}", f"{p['duty']:g}",
                f"{p['model_time_s'] * 1e6:.3g}", f"{p['baseline_time_s'] * 1e3:.3g}",
                f"{p['speedup']:,.0f}x", f"{p['abs_dv_model_fine_dimensionless']:.2g}",
                f"{p['abs_dv_baseline_fine_dimensionless']:.2g}"] for p in points]),
        '(|dV| dimensionless: V c / (F0 omega).)'])
    return rows, detail


def _unknown(case: dict) -> int:
    return sum(n for status, n in case.get('statuses', {}).items() if status.startswith('unknown'))


def _map_statuses(case: dict) -> str:
    """Known points (the long-run averages among them) and the unknown ones by reason."""
    statuses = case.get('statuses')
    if not statuses:
        return f"{case['converged']:,} converged"
    reasons = ', '.join(f"{n:,} {status.removeprefix('unknown_').replace('_', ' ')}"
                        for status, n in statuses.items() if status.startswith('unknown') and n)
    return (f"{statuses['known']:,} known ({statuses['averaged']:,} long-run averages)"
            + (f", unknown: {reasons}" if reasons else ', none unknown'))


def velocity_map(data: dict) -> Section:
    grid = field(data, 'grid')
    extended = field(data, 'electromechanical')
    model = extended['model']
    grid_text = (f"periods {grid['period_min'] * 1e3:g}-{grid['period_max'] * 1e3:g} ms, "
                 f"step {grid['step'] * 1e3:g} ms")
    rows = [(f"full default map, {run['points']:,} points ({grid_text}), {run['jobs']} "
             f"job{'s' if run['jobs'] > 1 else ''}",
             f"**{run['build_s']:.3g} s**, {run['converged']:,} converged",
             f"< {run['goal_s']:g} s", met(run['meets_goal'])) for run in field(data, 'runs')]
    rows.append((
        f"map of the electromechanical model (coil time constant "
        f"{model['coil_time_constant'] * 1e3:g} ms, force gradient {model['force_gradient']:g} "
        f"1/m), {extended['points']:,} points",
        f"**{extended['build_s']:.3g} s** on {extended['jobs']} jobs ({extended['cpu_s']:.3g} s "
        f"CPU), {_map_statuses(extended)}; "
        f"solve_ivp with events {extended['baseline_s_per_point']:.3g} s per point "
        f"({extended['speedup_over_baseline']:,.0f}x); largest \\|dV\\|/V at the sampled points "
        f"{extended['max_rel_dv_map_vs_baseline']:.2g}",
        f"<= {extended['goal_s']:g} s", met(extended['meets_goal'])))
    stops = data.get('with_stops')
    if stops:
        rows.append((
            f"the same with end stops ({stops['model']['stop_backward'] * 1e3:g} mm behind, "
            f"{stops['model']['stop_forward'] * 1e3:g} mm ahead, restitution "
            f"{stops['model']['restitution']:g}), {stops['points']:,} points",
            f"**{stops['build_s']:.3g} s** on {stops['jobs']} jobs ({stops['cpu_s']:.3g} s CPU), "
            f"{_map_statuses(stops)}; without the long-run averages "
            f"{stops['without_averaging']['known']:,} known",
            f"<= {stops['goal_s']:g} s, none unknown", met(stops['meets_goal'] and not _unknown(stops))))
    detail = '\n\n'.join([
        f"Map file {field(data, 'file_bytes'):,} bytes, saved in {field(data, 'save_s') * 1e3:.3g} "
        f"ms, loaded in {field(data, 'load_s') * 1e3:.3g} ms; choosing (T, tau) for a velocity "
        f"takes {field(data, 'choose_s_per_command') * 1e6:.3g} us. Speed-up of 2 jobs over 1: "
        f"{field(data, 'speedup_jobs2_over_jobs1'):.3g}x.",
        f"Electromechanical baseline: {extended['baseline']}, at "
        f"{len(extended['baseline_sample_points'])} sampled (T, tau) points."])
    return rows, detail


def model_family(data: dict) -> Section:
    steady = field(data, 'steady_state')
    model = field(data, 'model')
    rows = [
        (f"steady state of the electromechanical model against solve_ivp, "
         f"{len(steady['points'])} points",
         f"{steady['mean_model_time_s'] * 1e3:.3g} ms against "
         f"{steady['mean_baseline_time_s']:.3g} s "
         f"per point (mean): {steady['speedup']:,.0f}x", '', ''),
    ]
    model_text = ', '.join(f'{name} = {value:g}' for name, value in model.items())
    detail = '\n\n'.join([
        f'Model: {model_text} (SI). Baseline: {field(data, "baseline")}. Fine reference: '
        f'{field(data, "fine_reference")}.',
        table(['T (s)', 'tau', 'model (ms)', 'solve_ivp (s)', 'speedup', 'model error vs fine',
               'solve_ivp error vs fine', 'model vs 4x steps'],
              [[f"{p['period_s']:g}", f"{p['duty']:g}", f"{p['model_time_s'] * 1e3:.3g}",
                f"{p['baseline_time_s']:.3g}", f"{p['speedup']:,.0f}x",
                f"{p['rel_error_model_vs_fine']:.2g}", f"{p['rel_error_baseline_vs_fine']:.2g}",
                f"{p['rel_error_model_vs_4x_steps']:.2g}"] for p in steady['points']]),
        '(errors relative to V)'])
    return rows, detail


def identification(data: dict) -> Section:
    given, auto = field(data, 'given'), field(data, 'auto')
    one = field(data, 'one_evaluation_from_rest_s')
    rows = [
        (f"identification with the global stage: {len(given['fit'])} parameters "
         f"({', '.join(given['fit'])}) from {field(data, 'points')} points, {field(data, 'jobs')} jobs",
         f"**{given['wall_s']:.3g} s** ({given['cpu_s']:.3g} s CPU), {given['evaluations']} model evaluations "
         f"({given['design_points']} in the design); verdict {given['verdict']}",
         f"<= {field(data, 'goal_s'):g} s", met(field(data, 'meets_goal'))),
        ("`--fit auto` on the same points",
         f"{auto['wall_s']:.3g} s ({auto['cpu_s']:.3g} s CPU), {auto['evaluations']} evaluations; chose "
         f"{', '.join(auto['fitted'])}; verdict {auto['verdict']}", '', ''),
    ]
    parts = [f"Data: `{field(data, 'data')}` (an independent fixed-step integrator, 1 % noise), start "
             f"{field(data, 'start')}. Baseline of the same run: one evaluation of the model at all "
             f"{field(data, 'points')} points from rest, {one:.3g} s (the unit of the fit's work, most of "
             'which it does warm-started).']
    for label, record in (('given', given), ('auto', auto)):
        load = record['load_average_1min_before_after']
        parts.append(f"`--fit {'auto' if label == 'auto' else ','.join(record['fit'])}`: chi2/dof "
                     f"{record['chi2_reduced']:.3g}, {record['local_fits']} local fit(s); 1-minute load "
                     f"average {load[0]:.2g} before, {load[1]:.2g} after (a shared machine).")
        parts.append(table(['parameter', 'fitted', 'truth', 'relative error', '95 % interval', 'truth inside'],
                           [[name, f"{p['value']:.5g}", f"{p['truth']:g}",
                             '-' if p['relative_error'] is None else f"{p['relative_error']:+.2%}",
                             f"[{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}]", 'yes' if p['truth_in_ci95'] else '**no**']
                            for name, p in record['parameters'].items()]))
    return rows, '\n\n'.join(parts)


def cold_start(data: dict) -> Section:
    runs = field(data, 'warm_up_ready_runs_s')
    rows = [(f"`{field(data, 'up_command')}` to \"suite ready\"",
             f"after `capsubot prepare` on empty caches ({field(data, 'prepare_s'):.3g} s): "
             f"**{field(data, 'cold_up_ready_s'):.3g} s**; warm caches "
             f"{field(data, 'warm_up_ready_s'):.3g} s (median of {len(runs)}); empty caches "
             f"without prepare {field(data, 'unprepared_up_ready_s'):.3g} s", '', '')]
    detail = ('Each case has caches of its own (CAPSUBOT_CACHE_DIR, NUMBA_CACHE_DIR, '
              'XDG_CACHE_HOME in a new folder). Warm runs: '
              + ', '.join(f'{value:.3g} s' for value in runs) + '.')
    return rows, detail


def simulator(data: dict) -> Section:
    goals = field(data, 'goals')
    lateness = field(data, 'real_time.node_publish_lateness_ms')
    jitter = field(data, 'real_time.receive_jitter_ms')
    factor = {case: field(data, f'{case}.real_time_factor')
              for case in ('afap_no_subscriber', 'afap_tracking_subscriber', 'afap_raw_subscriber')}
    rows = [
        ('simulator real-time factor, simulated time as fast as possible',
         f"{factor['afap_no_subscriber']:.3g} with no subscriber, "
         f"{factor['afap_tracking_subscriber']:.3g} with a tracking subscriber, "
         f"**{factor['afap_raw_subscriber']:.3g}** with state and tracking taken raw; the "
         f"library alone {field(data, 'library.real_time_factor'):.3g}",
         f">= {goals['real_time_factor_min']:g} with the raw subscriber",
         met(goals['real_time_factor_met'])),
        ('simulator in real time: lateness of the state samples',
         f"p50 {lateness['p50_median']:.2g} ms, **p99 {lateness['p99_median']:.2g} ms** (median "
         f"of {lateness['windows']} windows; worst p99 {lateness['p99_worst']:.2g} ms); receive "
         f"jitter p99 {jitter['p99']:.2g} ms",
         f"p99 < {goals['jitter_p99_ms_max']:g} ms",
         met(goals['node_jitter_met'] and goals['receive_jitter_met'])),
    ]
    received = field(data, 'real_time')
    detail = (f"Real time: {received['received']:,} of {received['expected']:,} state samples "
              f"received in {received['seconds']:g} s, stamps on the 1 ms grid: "
              f"{'yes' if received['stamps_on_1ms_grid'] else 'no'}; sleep overshoot p99 "
              f"{field(data, 'sleep_overshoot_ms.p99'):.2g} ms (the machine's own baseline).")
    return rows, detail


def driver_latency(data: dict) -> Section:
    goal = field(data, 'goal_p99_ms')
    lead = field(data, 'driver_parameters.schedule_lead_time')

    def figure(key: str) -> str:
        stats = field(data, key)
        return f"p50 {stats['p50_ms']:.2g} ms, **p99 {stats['p99_ms']:.2g} ms**"

    rows = [(f'driver latency, PWM command to schedule published ({field(data, "samples")} '
             'commands)', figure('command_to_schedule'), f'p99 < {goal:g} ms',
             met(field(data, 'command_to_schedule.p99_ms') < goal)),
            (f'driver latency, PWM command to list running on the emulated N6700 (includes the '
             f'{lead * 1e3:g} ms lead)', figure('command_to_list_running'), f'p99 < {goal:g} ms',
             met(field(data, 'command_to_list_running.p99_ms') < goal))]
    keys = ('command_to_schedule', 'command_to_list_running', 'trigger_lateness_from_stopped',
            'trigger_lateness_on_change', 'baseline_dds_one_way', 'baseline_scpi_idn_round_trip')
    detail = '\n\n'.join([
        table(['figure', 'p50 (ms)', 'p99 (ms)', 'max (ms)'],
              [[key.replace('_', ' '), f"{field(data, key)['p50_ms']:.3g}",
                f"{field(data, key)['p99_ms']:.3g}", f"{field(data, key)['max_ms']:.3g}"]
               for key in keys]),
        f"{field(data, 'machine_note')}; the baselines are DDS one way and an SCPI `*IDN?` round "
        'trip to the emulator, measured in the same run.'])
    return rows, detail


def recorder(data: dict) -> Section:
    throughput = field(data, 'throughput')
    suite = field(data, 'suite')
    sigkill = field(data, 'sigkill')
    if throughput['max_zero_drop_rate'] > 0:
        throughput_text = (f"**{throughput['max_zero_drop_rate']:,.0f} msg/s with zero drops** "
                           f"({throughput['max_zero_drop_topics']} topics)")
    else:
        first = throughput['steps'][0]
        throughput_text = (f"no step without drops: {first['dropped']} of {first['published']:,} "
                           f"lost at {first['topics']} topics "
                           f"({first['achieved_rate']:,.0f} msg/s, "
                           f"load average {first['load_average_1min']:.1f})")
    topics = suite['topics']
    periodic = ('/capsubot/state', '/capsubot/tracking')
    lost = ', '.join(f"{topics[name]['dropped']} of "
                     f"{topics[name]['received'] + topics[name]['dropped']:,} on {name}"
                     for name in periodic if name in topics)
    default_policy = f"{sigkill['default_flush_interval_s']:g}"
    policies = sigkill['policies']
    others = ', '.join(f"flush every {name} s: at most {policy['max_loss_s']:.3g} s"
                       for name, policy in policies.items() if name != default_policy)
    rows = [
        (f"recorder throughput, {throughput['message_type']} at "
         f"{throughput['rate_per_topic_hz']:g} Hz per topic",
         f"{throughput_text}; limited by {throughput['limited_by']}",
         f">= {throughput['goal_msg_per_s']:,} msg/s, no drops", met(throughput['goal_met'])),
        (f"recorder beside the running suite ({suite['seconds_driving']:.0f} s of driving, load "
         f"average {suite['load_average_1min']:.1f})",
         f"lost {lost}; {suite['dropped_total']} dropped on all topics; "
         f"{suite['cpu_share']['recorder']:.0%} of a core, "
         f"{suite['recorder_cpu_us_per_message']:.0f} us CPU per message at "
         f"{suite['messages_per_s']:,.0f} msg/s (receive-only reader: "
         f"{suite['baseline_receive_only']['cpu_us_per_message']:.0f} us)",
         '0 drops', met(suite['zero_drops'])),
        (f"what a SIGKILL of the recorder takes (flush every {default_policy} s, fsync)",
         f"**at most {policies[default_policy]['max_loss_s']:.3g} s**, mean "
         f"{policies[default_policy]['mean_loss_s']:.3g} s over "
         f"{len(policies[default_policy]['losses_s'])} kills ({others})",
         f"<= {sigkill['goal_max_loss_s']:g} s", met(sigkill['goal_met'])),
    ]
    detail = '\n\n'.join([
        'Throughput steps:',
        table(['topics', 'asked (msg/s)', 'achieved (msg/s)', 'published', 'written', 'dropped',
               'recorder CPU per message (us)', 'load average'],
              [[str(step['topics']), f"{step['target_rate']:,.0f}", f"{step['achieved_rate']:,.0f}",
                f"{step['published']:,}", f"{step['written']:,}", str(step['dropped']),
                f"{step['recorder_cpu_us_per_message']:.0f}", f"{step['load_average_1min']:.1f}"]
               for step in throughput['steps']]),
        'The recorder beside the running suite, per topic:',
        table(['topic', 'received', 'written', 'dropped', 'reasons', 'sent before matching'],
              [[f'`{name}`', f"{counts['received']:,}", f"{counts['written']:,}",
                str(counts['dropped']),
                ', '.join(f'{reason} {count}' for reason, count in
                          counts.get('dropped_by_reason', {}).items()) or '-',
                str(counts['sent_before_matching'])] for name, counts in topics.items()]),
        'CPU share of each node meanwhile: ' + ', '.join(
            f'{node} {share:.0%}' for node, share in suite['cpu_share'].items()) + '.'])
    return rows, detail


def tracker(data: dict) -> Section:
    goal = field(data, 'goal')
    frames = field(data, 'frames')
    pipeline = field(data, 'modes.pipeline')
    baseline = field(data, 'modes').get('baseline: OpenCV detector')
    if baseline is None:
        raise ResultsError("bench/results/tracker.json has no 'modes.baseline: OpenCV detector'")
    size = f"{frames['width']}x{frames['height']} mono, {frames['fps']:g} fps"

    def figure(mode: dict, clock: str) -> str:
        stats = mode[clock]
        return f"{stats['frames_per_s']:.0f} frames/s, p99 {stats['p99_s'] * 1e3:.2g} ms"

    rows = [(f'tracker, frame to positions ({size}, one core), CPU time',
             f"**{figure(pipeline, 'cpu')}**; OpenCV's detector alone {figure(baseline, 'cpu')}",
             f">= {goal['frames_per_s']:g} frames/s, p99 < {goal['latency_p99_s'] * 1e3:g} ms",
             met(goal['met_cpu_time'])),
            (f'tracker, frame to positions ({size}, one core), wall clock',
             f"{figure(pipeline, 'wall')}; OpenCV's detector alone {figure(baseline, 'wall')}",
             f"p99 < {goal['latency_p99_s'] * 1e3:g} ms", met(goal['met_wall_clock']))]
    track = field(data, 'track_video')
    video = f"{track['seconds']:g} s {track['width']}x{track['height']} {track['fps']:g} fps mp4"
    rows.append((f"capsubot track of a {video} ({track['cpus']} CPUs)",
                 f"**{track['wall_s']:.1f} s** ({track['cpu_s']:.1f} s CPU); decoding alone "
                 f"{track['decode_only_wall_s']:.1f} s", f"< {track['goal_wall_s']:g} s", met(track['met'])))
    detail = table(['mode', 'frames/s (CPU)', 'p50 (ms, CPU)', 'p99 (ms, CPU)', 'p99 (ms, wall)'],
                   [[name, f"{mode['cpu']['frames_per_s']:.0f}", f"{mode['cpu']['p50_s'] * 1e3:.3g}",
                     f"{mode['cpu']['p99_s'] * 1e3:.3g}", f"{mode['wall']['p99_s'] * 1e3:.3g}"]
                    for name, mode in field(data, 'modes').items()])
    detail += (f"\n\nRendered frames at {frames['metres_per_pixel'] * 1e3:g} mm per pixel with "
               f"{frames['exposure_s'] * 1e3:g} ms of motion blur and noise of "
               f"{frames['noise_grey_levels']:g} grey levels; position error RMS "
               f"{pipeline['housing_rms_error_m'] * 1e3:.3f} mm (housing), "
               f"{pipeline['core_rms_error_m'] * 1e3:.3f} mm (core); OpenCV {field(data, 'opencv')}.")
    detail += (f"\n\n`capsubot track` of a {video} of the run going back and forth (decoding and tracking "
               f"in two threads): {track['wall_s']:.1f} s wall, {track['cpu_s']:.1f} s CPU, "
               f"{track['frames'] / track['wall_s']:.0f} frames/s, {track['positions']} of {track['frames']} "
               f"frames with both markers, at a load average of {track['load_average_1min']:.1f}; "
               f"decoding the file alone takes {track['decode_only_wall_s']:.1f} s.")
    return rows, detail


def latched_history(data: dict) -> Section:
    cases = {case['depth']: case for case in field(data, 'cases')}
    goal = field(data, 'goal_depth')
    suite, baseline = cases[goal], cases[min(cases)]
    rows = [(f"latched topic at {field(data, 'rate_hz'):g} Hz, recorder stopped "
             f"{field(data, 'stopped_s'):g} s: lost with writer depth {goal} (the schedule's and "
             'supply state\'s)', f"**{suite['missed_in_dds']} of {suite['published']}** "
                                   f"(depth {baseline['depth']}: {baseline['missed_in_dds']})",
             'none lost', met(suite['missed_in_dds'] == 0))]
    detail = table(['writer depth', 'published', 'published while stopped', 'in the bag', 'missed in DDS'],
                   [[str(c['depth']), str(c['published']), str(c['published_while_stopped']),
                     str(c['in_bag']), str(c['missed_in_dds'])] for c in cases.values()])
    return rows, detail + ('\n\nA sample the recorder has not taken is re-sent only while the writer '
                           'keeps it; the baseline is the depth 1 the latched topics had.')


def calibration_recipe(data: dict) -> Section:
    parameters = field(data, 'parameters')
    drive = field(data, 'drive')
    worst = max(abs(p['relative_error']) for p in parameters.values() if p['relative_error'] is not None)
    identified = all(p['identified'] is not None for p in parameters.values())
    driven = max(abs(d['relative_error']) for d in drive)
    table1 = min(abs(d['table1_relative_error']) for d in drive)
    rows = [(f"calibration recipe in simulated time: {', '.join(parameters)} of a prototype identified "
             f"from {field(data, 'points')} points", f'**within {100 * worst:.2g} %**' if identified
             else 'not all identified', 'all identified, within 1 %', met(identified and worst < 0.01)),
            ('the prototype driven by the identified map (velocity error)',
             f'**within {100 * driven:.2g} %** (Table 1 would be {100 * table1:.2g} % or more off there)',
             'within 3 %', met(driven < 0.03))]
    detail = ('The run of `scripts/calibration_recipe.sh`; its commands and figures are in '
              '[calibration](calibration.md#the-recipe).')
    return rows, detail


def lockstep(data: dict) -> Section:
    cases = field(data, 'cases')
    same = field(data, 'idle_vs_loaded')
    goals, goals_met = field(data, 'goals'), field(data, 'met')
    idle, loaded = field(data, 'cases.lockstep_idle'), field(data, 'cases.lockstep_loaded')
    real_time = cases.get('real_time')
    baseline = (f"; real time {real_time['wall_s']:.3g} s" if real_time else '')
    rows = [
        (f"lockstep at `--real-time-factor max`, {field(data, 'profile_s'):g} s closed-loop "
         'profile with the recorder: the same run idle and beside '
         f"{field(data, 'busy_loops')} busy loops",
         f"{same['stretches']} stretches, largest velocity difference "
         f"**{same['max_velocity_difference_m_s']:.3g} m/s**, largest housing position "
         f"difference {same['max_position_difference_m']:.3g} m over "
         f"{same['compared_positions']:,} samples",
         f"within {goals['same_within_m_s']:g} m/s", met(goals_met['same'])),
        ('lockstep at `--real-time-factor max` against real time, recorder on',
         f"**{field(data, 'speedup_over_real_time'):.3g}x** ({idle['wall_s']:.3g} s wall, load "
         f"average {idle['load_average_1min_before']:.1f}; beside the busy loops "
         f"{loaded['wall_s']:.3g} s{baseline})",
         f">= {goals['speedup']:g}x on an idle 2-core machine", met(goals_met['speedup'])),
    ]
    headers = ['case', 'wall s', 'simulated s per wall s', 'load before', 'recorder drops',
               'CPU s per simulated s (node: s)']
    lines = [[case, f"{result['wall_s']:.3g}", f"{field(data, 'profile_s') / result['wall_s']:.3g}",
              f"{result['load_average_1min_before']:.1f}", str(result['recorder_dropped']),
              ', '.join(f'{node} {value:.3g}' for node, value in result['cpu_s_per_simulated_s'].items())]
             for case, result in cases.items()]
    stretches = [[f"{a['commanded_m_s']:+.4f}", f"{a['measured_m_s']:+.6f}",
                  f"{b['measured_m_s']:+.6f}", f"{abs(a['measured_m_s'] - b['measured_m_s']):.2g}"]
                 for a, b in zip(idle['stretches'], loaded['stretches'], strict=False)]
    detail = (f"Profile `{field(data, 'profile')}` driven by `capsubot drive` at 20 Hz; each "
              f"stretch measured after {field(data, 'settle_s'):g} s as `capsubot demo` measures it."
              '\n\n' + table(headers, lines) + '\n\n'
              + table(['commanded m/s', 'idle m/s', 'loaded m/s', 'difference m/s'], stretches))
    return rows, detail


SECTIONS: dict[str, tuple[str, str, Callable[[dict], Section]]] = {
    # results file stem: (heading, benchmark script, renderer)
    'steady_state': ('Steady state of the exact model', 'bench/bench_steady_state.py',
                     steady_state),
    'map': ('Velocity map', 'bench/bench_map.py', velocity_map),
    'model_family': ('Model family', 'bench/bench_model_family.py', model_family),
    'identify': ('Identification', 'bench/bench_identify.py', identification),
    'cold_start': ('Start-up', 'bench/bench_cold_start.py', cold_start),
    'sim': ('Simulator', 'bench/bench_sim.py', simulator),
    'lockstep': ('Lockstep simulated time', 'bench/bench_lockstep.py', lockstep),
    'driver_latency': ('Driver latency', 'bench/bench_driver_latency.py', driver_latency),
    'recorder': ('Recorder', 'bench/bench_recorder.py', recorder),
    'latched_history': ('Latched topics and a stalled recorder', 'bench/bench_latched_history.py',
                        latched_history),
    'calibration_recipe': ('Calibration recipe', 'scripts/calibration_recipe.sh', calibration_recipe),
    'tracker': ('Marker tracker', 'bench/bench_tracker.py', tracker),
}

HEADER = """\
# Performance

<!-- GENERATED by scripts/generate_performance_docs.py from bench/results/*.json: do not edit.
     `make bench` measures and regenerates it; tests/test_docs.py checks it. -->

Every figure here comes from `bench/results/<name>.json`, written by the benchmark named
beside it. `make bench` runs them all one after the other and rewrites this page;
`make bench BENCH_ARGS=bench/bench_map.py` runs one (then
`python scripts/generate_performance_docs.py`). Each benchmark measures a baseline in the
same run (the library alone, scipy's solve_ivp, DDS one way, an SCPI round trip, a
receive-only subscriber) and records the load average, since on a shared machine the
wall-clock figures of the simulator, the driver and the recorder get worse under load.
"""


def load_results(directory: pathlib.Path = RESULTS_DIR) -> dict[str, dict]:
    """Every results file, by name, in a fixed order."""
    return {path.stem: json.loads(path.read_text(encoding='utf-8'))
            for path in sorted(directory.glob('*.json'))}


def render(results: dict[str, dict]) -> str:
    """The Markdown page for these results (ResultsError if one has no section)."""
    unknown = sorted(set(results) - set(SECTIONS))
    if unknown:
        raise ResultsError(f'no section for bench/results/{unknown[0]}.json: add one to '
                           f'{pathlib.Path(__file__).name}')
    summary_rows: list[list[str]] = []
    details: list[str] = []
    for name, (heading, script, renderer) in SECTIONS.items():
        if name not in results:
            continue
        data = results[name]
        rows, detail = renderer(data)
        anchor = heading.lower().replace(' ', '-')
        for what, figure, goal, goal_met in rows:
            summary_rows.append([what, figure, goal or '-', goal_met or '-',
                                 f'[{script}](#{anchor})'])
        details.append(f'## {heading}\n\n`{script}`, {measured_on(data)}.\n\n{detail}\n')
    summary = table(['what', 'figure', 'goal', 'met', 'benchmark'], summary_rows)
    return f'{HEADER}\n## Summary\n\n{summary}\n\n' + '\n'.join(details)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--check', action='store_true',
                        help=f'exit 1 if {OUTPUT.relative_to(ROOT)} differs from the results')
    args = parser.parse_args(argv)
    try:
        text = render(load_results())
    except ResultsError as error:
        print(f'generate_performance_docs: {error}', file=sys.stderr)
        return 1
    if args.check:
        if not OUTPUT.is_file() or OUTPUT.read_text(encoding='utf-8') != text:
            print(f'{OUTPUT.relative_to(ROOT)} is out of date: run '
                  'python scripts/generate_performance_docs.py', file=sys.stderr)
            return 1
        return 0
    OUTPUT.write_text(text, encoding='utf-8')
    print(f'wrote {OUTPUT.relative_to(ROOT)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
