"""`capsubot sweep | identify | map build`: calibration experiments and what is made of them.

sweep      drives the running suite through a duty or period sweep (sect. 7), to record.
identify   fits model parameters to recorded sweeps and tables of measured velocities.
map build  computes the controller's velocity map from a model (Table 1 or an identified
           model file) or interpolates it from measured velocities.

The measurements: bags of `capsubot sweep` recordings (one point per stretch of constant
command, x_t / t as `capsubot analyze` measures it) and points tables (FILE.csv, columns
period_s, duty, amplitude_v, velocity_mps[, velocity_uncertainty_mps]). Heavy imports
(numpy, the model, rclpy) happen inside the subcommands so that `capsubot --help` stays fast.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

from capsubot_common import names
from capsubot_common.arguments import available_cores, bounded_float, positive_int
from capsubot_controller.cli import map_commands
from capsubot_sim.arguments import add_model_argument, load_model_argument

EXIT_IDENTIFIED, EXIT_NOT_EXPLAINED, EXIT_BAD_INPUT, EXIT_NOT_IDENTIFIABLE = 0, 1, 2, 3
EXIT_DAMAGED = 1  # a recording with damaged stretches: nothing fitted across them


class MeasurementError(ValueError):
    """Measurements that cannot be used; `damaged`: because a recording has damaged stretches."""

    def __init__(self, message: str, damaged: bool = False):
        super().__init__(message)
        self.damaged = damaged


def add_subcommands(subparsers) -> None:
    """Add `sweep`, `identify` and `map build` to the `capsubot` parser."""
    _add_sweep(subparsers)
    _add_identify(subparsers)
    _add_map_build(map_commands(subparsers))


def _add_sweep(subparsers) -> None:
    sweep = subparsers.add_parser(
        'sweep', help='drive the running suite through a duty or period sweep',
        description='Publish PwmCommand on /capsubot/pwm for each point of a sweep, held for '
                    '--dwell seconds and kept alive against the driver watchdog, then stop. '
                    'Duty sweep: --period with --duties; period sweep: --duty with --periods. '
                    'Lists are start:stop:step or comma separated. Record it with `capsubot record`.')
    sweep.add_argument('--period', type=float, default=None, metavar='S', help='fixed period (duty sweep)')
    sweep.add_argument('--duties', default=None, metavar='LIST', help='duties, e.g. 0.1:0.9:0.05')
    sweep.add_argument('--duty', type=float, default=None, help='fixed duty (period sweep)')
    sweep.add_argument('--periods', default=None, metavar='LIST', help='periods in s, e.g. 0.05:0.15:0.01')
    sweep.add_argument('--amplitude', type=float, required=True, metavar='V', help='on-voltage')
    sweep.add_argument('--dwell', type=float, required=True, metavar='S', help='time each point is held')
    sweep.add_argument('--keepalive-rate', type=float, default=10.0, metavar='HZ',
                       help='re-publish rate of the command (default 10 Hz)')
    sweep.add_argument('--topic', default='capsubot/pwm',
                       help='command topic; a relative name is in --namespace (default capsubot/pwm)')
    names.add_namespace_option(sweep, 'drive the robot of the suite under NS')
    sweep.add_argument('--sim-time', action='store_true', help='dwell in simulated seconds (/clock)')
    sweep.set_defaults(func=_sweep)


def _add_map_build(commands) -> None:
    from capsubot_controller import defaults

    positive = bounded_float(0.0)
    build = commands.add_parser(
        'build', help='compute a map file from a model or from measurements',
        description='Compute V(T, tau) for every period on the step grid in [period-min, '
                    'period-max] and every whole number of on-steps, and write one map file: from the '
                    'model (Table 1, or --model FILE, e.g. identified by `capsubot identify`), or '
                    'interpolated from measured velocities (--from-points, --from-bag) where no model '
                    'fits. The file records what it was built from.')
    build.add_argument('--out', required=True, help='map file to write (.npz)')
    build.add_argument('--period-min', type=positive, default=defaults.DEFAULT_PERIOD_MIN,
                       metavar='S', help='shortest period, s (default %(default)s)')
    build.add_argument('--period-max', type=positive, default=defaults.DEFAULT_PERIOD_MAX,
                       metavar='S', help='longest period, s (default %(default)s)')
    build.add_argument('--step', type=positive, default=defaults.DEFAULT_STEP, metavar='S',
                       help="the supply's time step, s (default %(default)s)")
    build.add_argument('--amplitude', type=positive, default=None, metavar='V',
                       help=f'on-voltage U0, V (default: {defaults.DEFAULT_AMPLITUDE} V for a model map; for a '
                            'measured map the one the points share)')
    source = build.add_mutually_exclusive_group()
    add_model_argument(source, 'the map')
    source.add_argument('--from-points', action='append', default=[], metavar='FILE.csv',
                        help='measured points: columns period_s, duty, amplitude_v, velocity_mps'
                             '[, velocity_uncertainty_mps] (repeatable, with --from-bag too)')
    build.add_argument('--from-bag', action='append', default=[], metavar='SWEEP',
                       help='a recorded sweep (bag): one point per stretch of constant command (repeatable)')
    build.add_argument('--settle', type=bounded_float(0.0, low_inclusive=True, unit='s'), default=0.0,
                       metavar='S', help='with --from-bag: seconds after each command change left out')
    _add_skip_damaged(build)
    build.add_argument('--jobs', type=positive_int, default=available_cores(), metavar='N',
                       help='worker processes (default: the cores available, %(default)s)')
    build.add_argument('--no-progress', action='store_true', help='no progress bar')
    build.set_defaults(func=_build_map)


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(',') if name.strip()]


def _add_identify(subparsers) -> None:
    from capsubot_sim.model.params import FIELDS

    parser = subparsers.add_parser(
        'identify', help='fit model parameters to measured average velocities',
        description='Fit the parameters named by --fit (any of: ' + ', '.join(FIELDS) + '; or auto: those '
                    'the data determine, chosen by forward selection) to measured average velocities by '
                    'weighted least squares, the others fixed at the starting model (--model, default '
                    'Table 1): a global stage (a Sobol design over the search ranges, in parallel) and '
                    'local least squares from the best starts, in bounded coordinates (log, logit), so '
                    'no interval leaves the physical range. Prints the verdict, the values with 95 % '
                    'confidence intervals, correlations and the residual. Exit status 0: identified; 1: '
                    'the model does not explain the data (chi2/dof far above 1; the worst points are '
                    'named), or a damaged recording; 3: it explains them but they do not determine '
                    'every fitted parameter; 2: bad input. Every point is listed with where it comes '
                    'from (bag, topic, sequence numbers, times, flags); a recording with a damaged '
                    'stretch (messages missing that say what ran) is not fitted unless --skip-damaged.')
    parser.add_argument('bags', nargs='*', metavar='BAG',
                        help='recordings of sweeps (bag directory or .mcap file): one point per stretch')
    parser.add_argument('--points', action='append', default=[], metavar='FILE.csv',
                        help='a points table: columns period_s, duty, amplitude_v, velocity_mps'
                             '[, velocity_uncertainty_mps], SI units (repeatable)')
    parser.add_argument('--fit', required=True, type=_names, metavar='NAMES',
                        help='comma-separated parameters to fit, e.g. mu,F0,coil_time_constant,force_gradient, '
                             'or auto')
    parser.add_argument('--candidates', type=_names, default=None, metavar='NAMES',
                        help='with --fit auto: the parameters it may choose from (default mu, F0, '
                             'coil_time_constant, force_exponent and the start model\'s force law)')
    parser.add_argument('--range', action='append', default=[], metavar='NAME=LOW:HIGH', dest='ranges',
                        help='bounds (SI) of a fitted parameter, also its search range, e.g. F0=1.0:1.6 '
                             '(repeatable; default: its physical range, searched over a typical span)')
    add_model_argument(parser, 'the starting point and the fixed parameters')
    parser.add_argument('--settle', type=bounded_float(0.0, low_inclusive=True, unit='s'), default=0.0,
                        metavar='S', help='seconds after each command change left out of a bag\'s stretches')
    _add_skip_damaged(parser)
    parser.add_argument('--out', default=None, metavar='FILE.yaml',
                        help='write the fitted model file (with the fit\'s statistics and what was fixed in '
                             'its identification: section), for --model and model_file')
    parser.add_argument('--plot', default=None, metavar='FILE.png',
                        help='plot of measured against fitted V (default with --out: FILE.png beside it)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON object: verdict, parameters, ci95, residual_rms_mps, points, ...')
    parser.add_argument('--jobs', type=positive_int, default=None, metavar='N',
                        help='processes evaluating parameter sets at once (default: the cores available)')
    parser.add_argument('--max-evaluations', type=positive_int, default=None, metavar='N',
                        help='model evaluations of all points at most, every stage counted (default 1000)')
    parser.add_argument('--design-points', type=non_negative_int, default=None, metavar='N',
                        help='points of the global stage\'s design (default 16 per fitted parameter, rounded '
                             'up to a power of 2; 0: a local fit from the start only)')
    parser.add_argument('--starts', type=positive_int, default=None, metavar='N',
                        help='local fits at most: from the start model, then from the best distinct design '
                             'points, until one explains the data (default 12)')
    parser.add_argument('--seed', type=non_negative_int, default=0, metavar='N',
                        help='seed of the design (default %(default)s)')
    parser.add_argument('--excursion-limit', type=bounded_float(0.0, unit='m'), default=1.0, metavar='M',
                        help='the core\'s swing beyond which a motion on a side without a stop is no valid '
                             'prediction (m, default %(default)s; e.g. the stroke, for a plausible fit)')
    parser.set_defaults(func=run_identify)


def non_negative_int(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be an integer >= 0, got {text!r}') from None
    if value < 0:
        raise argparse.ArgumentTypeError(f'must be an integer >= 0, got {value}')
    return value


def run_identify(args: argparse.Namespace) -> int:
    from capsubot_calibration import fit_verdict
    from capsubot_calibration import identify as ident
    from capsubot_calibration.fit_objective import EvaluationOptions
    from capsubot_calibration.fit_search import DEFAULT_STARTS, SearchSettings
    from capsubot_calibration.fit_space import parse_range
    from capsubot_calibration.identification_plot import plot_identification
    from capsubot_sim.model import save_model_file

    def fail(message: str) -> int:
        print(f'capsubot identify: {message}', file=sys.stderr)
        return EXIT_BAD_INPUT

    if not args.bags and not args.points:
        return fail('no measurements: give sweep bags and/or --points FILE.csv')
    auto = args.fit == [ident.AUTO]
    try:
        fit = ident.AUTO if auto else ident.check_fit_names(args.fit)
        if args.candidates is not None and not auto:
            raise ValueError('--candidates: only with --fit auto')
        candidates = None if args.candidates is None else ident.check_fit_names(args.candidates)
        ranges = dict(parse_range(text) for text in args.ranges)
    except ValueError as error:
        return fail(str(error))
    start = load_model_argument(args.model, 'capsubot identify')
    if start is None:
        return EXIT_BAD_INPUT
    try:
        points, sources, skipped = _read_measurements(args.points, args.bags, args.settle,
                                                      skip_damaged=args.skip_damaged)
    except MeasurementError as error:
        print(f'capsubot identify: {error}', file=sys.stderr)
        return EXIT_DAMAGED if error.damaged else EXIT_BAD_INPUT
    quiet = args.json or not sys.stderr.isatty()
    if not args.json:
        print(points_text(points, skipped))

    def progress(evaluations: int) -> None:
        if not quiet:
            print(f'\rmodel evaluations: {evaluations}', end='', file=sys.stderr, flush=True)

    try:
        result = ident.identify(
            points, fit, start, jobs=available_cores() if args.jobs is None else args.jobs,
            max_evaluations=args.max_evaluations or ident.DEFAULT_MAX_EVALUATIONS, progress=progress,
            ranges=ranges, candidates=candidates,
            settings=SearchSettings(design_points=args.design_points, seed=args.seed,
                                    starts=DEFAULT_STARTS if args.starts is None else args.starts),
            options=EvaluationOptions(excursion_limit=args.excursion_limit))
    except ValueError as error:
        return fail(str(error))
    finally:
        if not quiet:
            print(file=sys.stderr)
    record = result.as_dict()
    record['sources'] = sources
    record['measurements'] = points_records(points)
    record['skipped_damaged'] = skipped
    files = {}
    if args.out:
        described = (f'fitted by capsubot identify to {len(points)} points ({", ".join(sources)}): '
                     f'{result.verdict.replace("_", " ")}; fitted {", ".join(result.fitted)}, every other '
                     'field fixed at the start model')
        path = save_model_file(args.out, result.params, description=described,
                               identification=ident.identification_section(result, sources))
        files['model'] = str(path)
    plot = args.plot or (str(pathlib.Path(args.out).with_suffix('.png')) if args.out else None)
    if plot:
        files['plot'] = str(plot_identification(points, result, plot, start=start))
    record['files'] = files
    if args.json:
        print(json.dumps(record))
    else:
        print(result.summary_text())
        for kind, path in files.items():
            print(f'wrote {kind}: {path}')
    return {fit_verdict.IDENTIFIED: EXIT_IDENTIFIED, fit_verdict.NOT_EXPLAINED: EXIT_NOT_EXPLAINED,
            fit_verdict.NOT_IDENTIFIABLE: EXIT_NOT_IDENTIFIABLE}[result.verdict]


def _add_skip_damaged(parser) -> None:
    parser.add_argument('--skip-damaged', action='store_true',
                        help="leave a bag's damaged stretches out (by default a damaged stretch, one "
                             'whose messages are missing from the recording, refuses the bag)')


def points_text(points, skipped: list[str]) -> str:
    """Every point with its provenance, and the damaged stretches left out."""
    lines = [f'{len(points)} points:']
    for index in range(len(points)):
        uncertainty = points.uncertainty[index]
        spread = f' +- {uncertainty:.3g}' if uncertainty == uncertainty else ''
        lines.append(f'  T {points.period[index]:.6g} s, tau {points.duty[index]:.6g}, '
                     f'U {points.amplitude[index]:.6g} V: V {points.velocity[index]:+.6g}{spread} m/s '
                     f'<- {points.origin[index]}')
    lines += [f'  left out (damaged): {text}' for text in skipped]
    return '\n'.join(lines)


def points_records(points) -> list[dict]:
    """The points as JSON records with their provenance (SI)."""
    def finite(value):
        return float(value) if value == value else None
    return [{'period_s': float(points.period[i]), 'duty': float(points.duty[i]),
             'amplitude_v': float(points.amplitude[i]), 'velocity_mps': float(points.velocity[i]),
             'velocity_uncertainty_mps': finite(points.uncertainty[i]), 'origin': points.origin[i]}
            for i in range(len(points))]


def _read_measurements(points_files, bags, settle: float, points_option: str = '', bag_option: str = '',
                       skip_damaged: bool = False):
    """(MeasuredPoints, sources, damaged stretches left out) of points tables and recorded
    sweeps; MeasurementError names the option (when given) and the file, and whether a
    recording was damaged. A bag still being recorded is refused; a bag a killed recorder
    left is read with a warning."""
    from capsubot_bag import rosbag2
    from capsubot_calibration.points import MeasuredPoints, PointsFileError, read_points_csv
    from capsubot_calibration.recorded_points import DamagedRecording, measured_points

    def named(option: str, error) -> str:
        return f'{option}: {error}' if option else str(error)

    parts, sources, skipped = [], [], []
    for path in points_files:
        try:
            parts.append(read_points_csv(path))
        except PointsFileError as error:
            raise MeasurementError(named(points_option, error)) from None
        sources.append(str(path))
    for bag in bags:
        try:
            check = rosbag2.check_bag(bag)
            if check.still_open_error():
                raise MeasurementError(named(bag_option, check.still_open_error()))
            for warning in check.warnings:
                print(f'warning: {warning}', file=sys.stderr)
            points, left_out = measured_points(bag, settle=settle, skip_damaged=skip_damaged)
        except DamagedRecording as error:
            raise MeasurementError(named(bag_option, error), damaged=True) from None
        except (rosbag2.BagError, ValueError, OSError) as error:
            raise MeasurementError(named(bag_option, error)) from None
        parts.append(points)
        skipped += left_out
        sources.append(str(bag))
    return MeasuredPoints.concatenate(parts), sources, skipped


def _sweep(args: argparse.Namespace) -> int:
    from capsubot_calibration import sweep
    try:
        points = sweep.plan(
            amplitude=args.amplitude, dwell=args.dwell, period=args.period,
            duties=sweep.parse_values(args.duties, '--duties') if args.duties is not None else (),
            duty=args.duty,
            periods=sweep.parse_values(args.periods, '--periods') if args.periods is not None else ())
    except ValueError as error:
        print(f'capsubot sweep: {error}', file=sys.stderr)
        return 2
    from capsubot_calibration.sweep_runner import run_sweep
    clock = 'simulated ' if args.sim_time else ''
    print(f'{len(points)} points, {sweep.total_time(points):.6g} {clock}s in all', flush=True)
    return run_sweep(points, topic=args.topic, keepalive_rate=args.keepalive_rate,
                     sim_time=args.sim_time, report=lambda line: print(line, flush=True),
                     namespace=args.namespace)


def _build_map(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from capsubot_calibration.measured_map import build_measured
    from capsubot_controller import defaults
    from capsubot_controller import velocity_map as vm

    if args.model and args.from_bag:
        print('capsubot map build: --model and --from-bag exclude each other (a map is from a model or '
              'from measurements)', file=sys.stderr)
        return 2
    try:
        grid = vm.MapGrid(period_min=args.period_min, period_max=args.period_max, step=args.step)
    except ValueError as error:
        print(f'capsubot map build: {error}', file=sys.stderr)
        return 2
    if args.from_points or args.from_bag:
        try:
            points, sources, skipped = _read_measurements(
                args.from_points, args.from_bag, args.settle, '--from-points', '--from-bag',
                skip_damaged=args.skip_damaged)
        except MeasurementError as error:
            print(f'capsubot map build: {error}', file=sys.stderr)
            return EXIT_DAMAGED if error.damaged else 2
        for text in skipped:
            print(f'left out (damaged): {text}')
        try:
            velocity_map = build_measured(points, grid, amplitude=args.amplitude, sources=sources)
        except ValueError as error:
            print(f'capsubot map build: {error}', file=sys.stderr)
            return 2
        known = int(velocity_map.converged.sum())
        print(f'measured map from {len(points)} points ({", ".join(sources)}), '
              f'{velocity_map.source["interpolation"]}: {known} of {len(velocity_map)} grid points known')
    else:
        params = load_model_argument(args.model, 'capsubot map build')
        if params is None:
            return 2
        amplitude = defaults.DEFAULT_AMPLITUDE if args.amplitude is None else args.amplitude
        with tqdm(total=grid.size, unit='point', desc='map', disable=args.no_progress) as bar:
            def progress(done: int) -> None:
                bar.update(done - bar.n)

            velocity_map = vm.build(params, grid=grid, amplitude=amplitude, jobs=args.jobs,
                                    progress=progress)
        known = int(velocity_map.converged.sum())
    if not known:
        print('capsubot map build: no point of the map has a velocity', file=sys.stderr)
        return 1
    path = velocity_map.save(args.out)
    print(f'wrote {path}: {len(velocity_map)} points ({known} known), '
          f'V from {np.nanmin(velocity_map.velocity):+.5f} to '
          f'{np.nanmax(velocity_map.velocity):+.5f} m/s')
    return 0
