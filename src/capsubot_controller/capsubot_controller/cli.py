"""`capsubot map show|query`: the velocity map from the command line (`map build` is
capsubot_calibration's: it makes maps from a model or from measurements).

Heavy imports (numpy, the model, matplotlib) happen inside the subcommands so
that `capsubot --help` stays fast.
"""
from __future__ import annotations

import json
import sys

from capsubot_common.arguments import command_group


def map_commands(subparsers):
    """The actions of `capsubot map` (show, query here; build from capsubot_calibration)."""
    return command_group(
        subparsers, 'map', help='build, draw or query the lookup map of V(T, tau)',
        description='The lookup map of the steady-state velocity V over PWM period T (s) '
                    'and duty tau, computed with the exact model.')


def add_subcommands(subparsers) -> None:
    """Add `map show` and `map query`."""
    from capsubot_controller import defaults

    commands = map_commands(subparsers)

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
