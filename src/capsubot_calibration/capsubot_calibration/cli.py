"""`capsubot identify`: fit model parameters to recorded sweeps and tables of measured velocities.

The measurements: bags of `capsubot sweep` recordings (one point per
stretch of constant command, x_t / t as `capsubot analyze` measures it) and
points tables (--points FILE.csv, columns period_s, duty, amplitude_v,
velocity_mps[, velocity_uncertainty_mps]). The fit: capsubot_sim.identify.
Lives here rather than in capsubot_sim because reading bags needs this
package; heavy imports happen inside the command.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

from capsubot_sim.cli import add_model_argument, bounded_float, load_model_argument

EXIT_IDENTIFIED, EXIT_NOT_IDENTIFIED, EXIT_BAD_INPUT = 0, 1, 2


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer >= 1, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be an integer >= 1, got {text!r}')
    return value


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(',') if name.strip()]


def add_identify(subparsers) -> None:
    """Add `identify` to the `capsubot` parser."""
    from capsubot_sim.model.params import FIELDS

    parser = subparsers.add_parser(
        'identify', help='fit model parameters to measured average velocities',
        description='Fit the parameters named by --fit (any of: ' + ', '.join(FIELDS) + ') to measured '
                    'average velocities by weighted least squares, the others fixed at the starting '
                    'model (--model, default Table 1). Prints the values with 95 % confidence '
                    'intervals, correlations and the residual, and says which parameters the data do '
                    'not determine. Exit status 0: every fitted parameter identified; 1: some not '
                    '(they keep their starting values in --out); 2: bad input.')
    parser.add_argument('bags', nargs='*', metavar='BAG',
                        help='recordings of sweeps (bag directory or .mcap file): one point per stretch')
    parser.add_argument('--points', action='append', default=[], metavar='FILE.csv',
                        help='a points table: columns period_s, duty, amplitude_v, velocity_mps'
                             '[, velocity_uncertainty_mps], SI units (repeatable)')
    parser.add_argument('--fit', required=True, type=_names, metavar='NAMES',
                        help='comma-separated parameters to fit, e.g. mu,F0,coil_time_constant,force_gradient')
    add_model_argument(parser, 'the starting point and the fixed parameters')
    parser.add_argument('--settle', type=bounded_float(0.0, low_inclusive=True, unit='s'), default=0.0,
                        metavar='S', help='seconds after each command change left out of a bag\'s stretches')
    parser.add_argument('--out', default=None, metavar='FILE.yaml',
                        help='write the identified model file (with the fit\'s statistics in its '
                             'identification: section), for --model and model_file')
    parser.add_argument('--plot', default=None, metavar='FILE.png',
                        help='plot of measured against fitted V (default with --out: FILE.png beside it)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object: parameters, ci95, residual_rms_mps, points, ...')
    parser.add_argument('--jobs', type=_positive_int, default=None, metavar='N',
                        help='processes for the Jacobian (default: the cores available)')
    parser.add_argument('--max-evaluations', type=_positive_int, default=400, metavar='N',
                        help='model evaluations of all points at most (default %(default)s)')
    parser.set_defaults(func=run_identify)


def _jobs(requested: int | None) -> int:
    import os
    if requested is not None:
        return requested
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def run_identify(args: argparse.Namespace) -> int:
    from capsubot_sim import identify as ident
    from capsubot_sim.model import save_model_file

    def fail(message: str) -> int:
        print(f'capsubot identify: {message}', file=sys.stderr)
        return EXIT_BAD_INPUT

    if not args.bags and not args.points:
        return fail('no measurements: give sweep bags and/or --points FILE.csv')
    try:
        names = ident.check_fit_names(args.fit)
    except ValueError as error:
        return fail(str(error))
    start = load_model_argument(args.model, 'capsubot identify')
    if start is None:
        return EXIT_BAD_INPUT
    parts, sources = [], []
    for path in args.points:
        try:
            parts.append(ident.read_points_csv(path))
        except ident.PointsFileError as error:
            return fail(str(error))
        sources.append(str(path))
    if args.bags:
        from . import analysis, rosbag2
        for bag in args.bags:
            try:
                parts.append(analysis.measured_points(bag, settle=args.settle))
            except (rosbag2.BagError, ValueError, OSError) as error:
                return fail(str(error))
            sources.append(str(bag))
    points = ident.MeasuredPoints.concatenate(parts)
    quiet = args.json or not sys.stderr.isatty()

    def progress(evaluations: int) -> None:
        if not quiet:
            print(f'\rmodel evaluations: {evaluations}', end='', file=sys.stderr, flush=True)

    try:
        result = ident.identify(points, names, start, jobs=_jobs(args.jobs),
                                max_evaluations=args.max_evaluations, progress=progress)
    except ValueError as error:
        return fail(str(error))
    finally:
        if not quiet:
            print(file=sys.stderr)
    record = result.as_dict()
    record['sources'] = sources
    files = {}
    if args.out:
        described = f'identified by capsubot identify from {len(points)} points ({", ".join(sources)})'
        if result.not_identifiable:
            described += '; not identified, kept at the start: ' + ', '.join(result.not_identifiable)
        path = save_model_file(args.out, result.identified_params, description=described,
                               identification=ident.identification_section(result, sources))
        files['model'] = str(path)
    plot = args.plot or (str(pathlib.Path(args.out).with_suffix('.png')) if args.out else None)
    if plot:
        files['plot'] = str(ident.plot_identification(points, result, plot, start=start))
    record['files'] = files
    if args.json:
        print(json.dumps(record))
    else:
        print(result.summary_text())
        for kind, path in files.items():
            print(f'wrote {kind}: {path}')
    identified = result.converged and not result.not_identifiable
    return EXIT_IDENTIFIED if identified else EXIT_NOT_IDENTIFIED
