"""`capsubot velocity` and `capsubot paper`: the model from the command line.

Heavy imports (numpy, numba, matplotlib) happen inside the subcommands so
that `capsubot --help` stays fast.
"""
from __future__ import annotations

import argparse
import json
import math

from capsubot_common.arguments import bounded_float
from capsubot_sim.arguments import add_model_argument, load_model_argument

_positive_seconds = bounded_float(0.0, unit='s')
_duty = bounded_float(0.0, 1.0)
_force = bounded_float(0.0, low_inclusive=True, unit='N')
_voltage = bounded_float(0.0, low_inclusive=True, unit='V')


def run_velocity(args: argparse.Namespace) -> int:
    """Print the steady-state average velocity of one PWM (period, duty)."""
    import sys

    from capsubot_sim.model import evaluate
    from capsubot_sim.model.steady import MAX_NATURAL_PERIODS, max_period

    params = load_model_argument(args.model, 'capsubot velocity')
    if params is None:
        return 2
    if args.period > max_period(params):
        print(f'capsubot velocity: argument --period: must lie in (0, {max_period(params):.6g}] s '
              f'({MAX_NATURAL_PERIODS} natural periods 2 pi / omega = {params.natural_period * 1e3:.4g} ms of '
              f'the model), got {args.period!r}', file=sys.stderr)
        return 2
    if args.amplitude_force is not None and not params.closed_form:
        print('capsubot velocity: argument --amplitude-force: this model\'s force depends on the coil '
              'current and the core position; give the on-voltage with --amplitude V', file=sys.stderr)
        return 2
    if args.amplitude_force is not None:
        result = evaluate(params, args.period, args.duty, force=args.amplitude_force)
        force, amplitude = args.amplitude_force, None
    else:
        amplitude = params.nominal_voltage if args.amplitude is None else args.amplitude
        result = evaluate(params, args.period, args.duty, amplitude=amplitude)
        force = abs(params.force_at_voltage(amplitude))
    predicted = result.usable

    def number(value: float) -> float | None:
        return value if math.isfinite(value) else None  # JSON has no inf or NaN

    if args.json:
        print(json.dumps({
            'velocity_mps': result.velocity if predicted else None,
            'velocity_dimensionless': result.velocity_dimensionless if predicted else None,
            'status': result.status,
            'reason': result.reason,
            'status_text': result.explain(params),
            'velocity_spread_mps': number(result.velocity_spread),
            'xi_min_m': number(result.xi_min),
            'xi_max_m': number(result.xi_max),
            'stop_hit': result.stop_hit,
            'impacts_per_period': result.impacts,
            'contact_fraction': result.contact_time / result.period,
            'converged': result.converged,
            'method': result.method,
            'periods': result.periods,
            'residual': result.residual,
            'period': args.period,
            'duty': args.duty,
            'amplitude_v': amplitude,
            'amplitude_force': force,
            'omega_T': args.period * params.omega,
            'distance_per_period_m': result.distance,
            'friction_work_per_period_j': result.friction_work,
            'stuck_fraction': result.stuck_time / result.period,
            'model': params.as_dict(),
        }))
    else:
        drive = f'force {force:g} N' if amplitude is None else f'{amplitude:g} V (force {force:g} N)'
        engine = 'exact' if params.closed_form else 'integrator'
        print(f'period {args.period:g} s (omega*T = {args.period * params.omega:.6g}), duty {args.duty:g}, '
              f'{drive}, model {args.model or "Table 1"} ({engine})')
        if predicted:
            print(f'V = {result.velocity:.9g} m/s')
            print(f'V c / (F0 omega) = {result.velocity_dimensionless:.9g}')
        print(result.explain(params))
        print(f'core excursion xi in [{result.xi_min:.6g}, {result.xi_max:.6g}] m; '
              f'stop hit: {"yes" if result.stop_hit else "no"}')
    return 0 if predicted else 1


def run_paper(args: argparse.Namespace) -> int:
    """Reproduce Figs. 2 and 3 and the symmetry check into a directory."""
    import pathlib

    from capsubot_sim.paper import reproduce

    model = None
    if args.model is not None:
        model = load_model_argument(args.model, 'capsubot paper')
        if model is None:
            return 2
    summary = reproduce(args.out, model=model, model_label=args.model_label or pathlib.Path(args.model or '').stem)
    print((pathlib.Path(args.out) / 'summary.md').read_text())
    matched = all(match['within_tolerance'] for match in summary['reproduction']['paper_matches'])
    return 0 if matched else 1


def add_subcommands(subparsers) -> None:
    """Add `velocity` and `paper` to the `capsubot` command line."""
    velocity = subparsers.add_parser(
        'velocity', help='steady-state average velocity of a PWM (exact model)',
        description='Average velocity V (eq. 6) of the steady periodic motion under PWM with the given '
                    'period and duty (Table 1 parameters, or --model FILE); where no periodic steady state '
                    'converges, the long-run average over whole periods (status averaged). Exit status 1 '
                    'if the model gives no velocity (status infeasible: it diverges or leaves its '
                    'validity), 2 for invalid input.')
    velocity.add_argument('--period', type=_positive_seconds, required=True, metavar='SECONDS',
                          help='PWM period T (s, > 0, at most 1000 natural periods of the model: 90.8 s '
                               'for Table 1)')
    velocity.add_argument('--duty', type=_duty, required=True, metavar='TAU',
                          help='duty cycle tau, fraction of the period with force on, in (0, 1)')
    amplitude = velocity.add_mutually_exclusive_group()
    amplitude.add_argument('--amplitude', type=_voltage, default=None, metavar='V',
                           help="on-voltage U0 (V, >= 0; default the model's nominal voltage, which "
                                'gives the force F0)')
    amplitude.add_argument('--amplitude-force', type=_force, default=None, metavar='N',
                           help='solenoid force while on (N, >= 0) instead of a voltage; only for models '
                                'without coil lag or force gradient')
    add_model_argument(velocity)
    velocity.add_argument('--json', action='store_true', help='print one JSON object instead of text')
    velocity.set_defaults(func=run_velocity)

    paper = subparsers.add_parser(
        'paper', help="reproduce the paper's Figs. 2 and 3 and the symmetry check",
        description='Write fig2.png/.csv, fig3.png/.csv and summary.md (sign changes of Fig. 3 located '
                    'with brentq, symmetry residual) into DIR; with --model also the overlaid model and '
                    "the prototype's measurements. Exit status 1 if a sign change of the Table 1 model is "
                    'more than 0.01*2pi from the paper.')
    paper.add_argument('--out', required=True, metavar='DIR', help='output directory (created if missing)')
    paper.add_argument('--model', default=None, metavar='FILE',
                       help='a model file (e.g. from `capsubot identify --out`) to overlay on Figs. 2 and 3 '
                            "beside the paper's measurements (Table 2, sect. 7.2)")
    paper.add_argument('--model-label', default=None, metavar='TEXT',
                       help='legend label of the overlaid model (default: the file name)')
    paper.set_defaults(func=run_paper)
