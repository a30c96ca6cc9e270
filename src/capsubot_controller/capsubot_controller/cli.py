"""`capsubot map build|show|query`: the velocity map from the command line.

Heavy imports (numpy, the model, matplotlib) happen inside the subcommands so
that `capsubot --help` stays fast.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from capsubot_sim.cli import add_model_argument, bounded_float, load_model_argument

_positive_float = bounded_float(0.0)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {text!r}')
    return value


def _available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def add_subcommands(subparsers) -> None:
    """Add `map` with its build, show and query subcommands."""
    from capsubot_controller import defaults

    parser = subparsers.add_parser(
        'map', help='build, draw or query the lookup map of V(T, tau)',
        description='The lookup map of the steady-state velocity V over PWM period T (s) '
                    'and duty tau, computed with the exact model.')
    commands = parser.add_subparsers(dest='map_command', required=True, metavar='ACTION')

    build = commands.add_parser(
        'build', help='compute a map file from a model or from measurements',
        description='Compute V(T, tau) for every period on the step grid in [period-min, '
                    'period-max] and every whole number of on-steps, and write one map file: from the '
                    'model (Table 1, or --model FILE, e.g. identified by `capsubot identify`), or '
                    'interpolated from measured velocities (--from-points, --from-bag) where no model '
                    'fits. The file records what it was built from.')
    build.add_argument('--out', required=True, help='map file to write (.npz)')
    build.add_argument('--period-min', type=_positive_float, default=defaults.DEFAULT_PERIOD_MIN,
                       metavar='S', help='shortest period, s (default %(default)s)')
    build.add_argument('--period-max', type=_positive_float, default=defaults.DEFAULT_PERIOD_MAX,
                       metavar='S', help='longest period, s (default %(default)s)')
    build.add_argument('--step', type=_positive_float, default=defaults.DEFAULT_STEP, metavar='S',
                       help="the supply's time step, s (default %(default)s)")
    build.add_argument('--amplitude', type=_positive_float, default=None, metavar='V',
                       help='on-voltage U0, V (default: %s V for a model map; for a measured map the '
                            'one the points share)' % defaults.DEFAULT_AMPLITUDE)
    source = build.add_mutually_exclusive_group()
    add_model_argument(source, 'the map')
    source.add_argument('--from-points', action='append', default=[], metavar='FILE.csv',
                        help='measured points: columns period_s, duty, amplitude_v, velocity_mps'
                             '[, velocity_uncertainty_mps] (repeatable, with --from-bag too)')
    build.add_argument('--from-bag', action='append', default=[], metavar='SWEEP',
                       help='a recorded sweep (bag): one point per stretch of constant command (repeatable)')
    build.add_argument('--settle', type=bounded_float(0.0, low_inclusive=True, unit='s'), default=0.0,
                       metavar='S', help='with --from-bag: seconds after each command change left out')
    build.add_argument('--jobs', type=_positive_int, default=_available_cores(), metavar='N',
                       help='worker processes (default: the cores available, %(default)s)')
    build.add_argument('--no-progress', action='store_true', help='no progress bar')
    build.set_defaults(func=_build)

    show = commands.add_parser(
        'show', help='draw V over (T, tau) as a heat map',
        description='Heat map of V (m/s) over period (s) and duty with the zero contour, '
                    'where the direction of motion flips.')
    show.add_argument('file', help='map file')
    show.add_argument('--out', required=True, help='image to write (PNG)')
    show.set_defaults(func=_show)

    query = commands.add_parser(
        'query', help='the command chosen for a velocity',
        description='Print the PWM point the controller chooses for a velocity.')
    query.add_argument('file', help='map file')
    query.add_argument('--velocity', required=True, type=float, metavar='V',
                       help='commanded velocity, m/s (sign = direction)')
    query.add_argument('--policy', choices=defaults.POLICIES, default='nearest',
                       help='nearest: any (T, tau); fixed_period: T where |V| is largest '
                            '(default %(default)s)')
    query.add_argument('--tolerance', type=float, default=defaults.DEFAULT_TOLERANCE,
                       metavar='M_PER_S', help='near-equal band for the energy tie-break, m/s '
                                              '(default %(default)s)')
    query.add_argument('--json', action='store_true', help='print JSON')
    query.set_defaults(func=_query)


def _measured_points(args):
    """MeasuredPoints of --from-points and --from-bag, and their sources; prints and returns None on error."""
    from capsubot_sim import identify

    parts, sources = [], []
    for path in args.from_points:
        try:
            parts.append(identify.read_points_csv(path))
        except identify.PointsFileError as error:
            print(f'capsubot map build: --from-points: {error}', file=sys.stderr)
            return None
        sources.append(str(path))
    if args.from_bag:
        from capsubot_bag import analysis, rosbag2
        for bag in args.from_bag:
            try:
                parts.append(analysis.measured_points(bag, settle=args.settle))
            except (rosbag2.BagError, ValueError, OSError) as error:
                print(f'capsubot map build: --from-bag: {error}', file=sys.stderr)
                return None
            sources.append(str(bag))
    return identify.MeasuredPoints.concatenate(parts), sources


def _build(args) -> int:
    import numpy as np
    from tqdm import tqdm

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
        measured = _measured_points(args)
        if measured is None:
            return 2
        points, sources = measured
        try:
            velocity_map = vm.build_measured(points, grid, amplitude=args.amplitude, sources=sources)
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


def _load(path: str):
    from capsubot_controller import velocity_map as vm

    try:
        return vm.load(path)
    except vm.MapFileError as error:
        print(f'capsubot map: {error}', file=sys.stderr)
        return None


def _show(args) -> int:
    velocity_map = _load(args.file)
    if velocity_map is None:
        return 1
    from capsubot_controller.plot import draw_map

    draw_map(velocity_map, args.out)
    print(f'wrote {args.out}')
    return 0


def _query(args) -> int:
    from capsubot_controller.choice import VelocityChooser

    velocity_map = _load(args.file)
    if velocity_map is None:
        return 1
    try:
        chooser = VelocityChooser(velocity_map, policy=args.policy, tolerance=args.tolerance,
                                  hysteresis=0.0)
        chosen = chooser.choose(args.velocity)
    except ValueError as error:
        print(f'capsubot map query: {error}', file=sys.stderr)
        return 2
    result = {
        'period': chosen.period,
        'duty': chosen.duty,
        'predicted_velocity': chosen.predicted_velocity,
        'saturated': chosen.saturated,
        'stopped': chosen.stopped,
        'on_steps': chosen.on_steps,
        'period_steps': chosen.period_steps,
        'energy_per_metre': (None if chosen.index is None
                             else float(velocity_map.energy_per_metre[chosen.index])),
        'message': chosen.message,
    }
    if args.json:
        print(json.dumps(result))
    else:
        state = 'stop (amplitude 0)' if chosen.stopped else \
            f'amplitude {velocity_map.amplitude:g} V'
        print(f'period {chosen.period:.4f} s, duty {chosen.duty:.4f} '
              f'({chosen.on_steps}/{chosen.period_steps} steps), {state}, predicted '
              f'{chosen.predicted_velocity:+.6f} m/s' + (' (saturated)' if chosen.saturated
                                                        else ''))
        if chosen.message:
            print(chosen.message)
    return 0
