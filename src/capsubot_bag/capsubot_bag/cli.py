"""`capsubot record | play | analyze | recover`: recording, replay and analysis of experiments.

record  runs the recorder node in this process until Ctrl-C (bag closed whole).
play    runs the player node until the bag is replayed (or Ctrl-C).
analyze prints the stretch table, Table 3 and the recording's completeness (the recorder's
        drops, gaps in the stamps of the periodic topics) of a bag; files go to --out.
        A file that cannot be read to its end (not MCAP, cut inside a record, damaged) is an
        error (exit code 1); a file the recorder did not close (killed) is read by scanning,
        with a warning; a bag still being recorded is refused (exit code 1). A damaged
        stretch (messages missing that say what ran) is listed, never measured, and no sweep
        is fitted across it (exit code 1) unless --skip-damaged.
recover makes a bag whole after its recorder was killed hard.
"""
from __future__ import annotations

import argparse
import sys

from capsubot_common import names
from capsubot_common.arguments import bounded_float
from capsubot_common.parameters import RetiredName, add_retired_option
from capsubot_sim.arguments import add_model_argument, load_model_argument


def add_subcommands(subparsers) -> None:
    """Add the bag subcommands to the `capsubot` parser."""
    record = subparsers.add_parser(
        'record', help='record topics to a rosbag2 MCAP bag',
        description='Record topics (all by default) to a rosbag2 bag in MCAP storage, like '
                    '`ros2 bag record -s mcap`; Ctrl-C closes the bag.')
    record.add_argument('-o', '--output', default='',
                        help='bag directory to create (default: rosbag2_YYYY_MM_DD-HH_MM_SS)')
    record.add_argument('--topics', nargs='+', default=[], metavar='TOPIC', help='topics to record')
    record.add_argument('--regex', default='', help='also record topics matching this regular expression')
    record.add_argument('--exclude', default='', help='do not record topics matching this regular expression')
    record.add_argument('--max-bag-size', type=int, default=0, metavar='BYTES',
                        help='start a new .mcap file after this many bytes (0: never)')
    record.add_argument('--max-bag-duration', type=float, default=0.0, metavar='S',
                        help='start a new .mcap file after this many seconds (0: never)')
    record.add_argument('--sim-time', action='store_true',
                        help='use simulated time (/clock) for log times; /clock is always recorded')
    record.set_defaults(func=_record)

    play = subparsers.add_parser(
        'play', help='replay a bag or .mcap file',
        description='Replay a recording with its recorded types and QoS, like `ros2 bag play`. '
                    'Services ~/pause and ~/resume (std_srvs/Trigger) of node /player pause it. '
                    'The command topics and the driver\'s are not replayed unless --with-commands.')
    play.add_argument('bag', help='bag directory or .mcap file')
    play.add_argument('--playback-rate', type=float, default=1.0, metavar='FACTOR',
                      help='speed factor: recorded intervals are divided by it (default 1)')
    add_retired_option(play, RetiredName('--rate', '--playback-rate', 'a speed factor, not Hz'))
    play.add_argument('--loop', action='store_true', help='replay again and again')
    play.add_argument('--topics', nargs='+', default=[], metavar='TOPIC', help='topics to replay (default all)')
    play.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                      help='start this many seconds after the first message')
    play.add_argument('--clock', action='store_true', help='publish /clock with the bag time')
    play.add_argument('--clock-frequency', type=float, default=100.0, metavar='HZ',
                      help='/clock rate with --clock (default 100 Hz)')
    play.add_argument('--delay', type=float, default=0.0, metavar='S',
                      help='wait this long before replaying, for subscribers to connect')
    play.add_argument('--start-paused', action='store_true', help='start paused (call /player/resume)')
    play.add_argument('--with-commands', action='store_true',
                      help='also replay the command topics (/cmd_vel, /capsubot/pwm) and the '
                           "driver's topics (schedule, supply_state, diagnostics); refused, and "
                           'replay stopped, while any node subscribes to a command topic or '
                           'publishes a driver topic, in any namespace (by default they are '
                           'never replayed)')
    play.set_defaults(func=_play)

    analyze = subparsers.add_parser(
        'analyze', help='velocities, eq. (15) fit and symmetry check of a recording',
        description='Cut a recording into stretches of constant command, measure the average '
                    'velocity x_t/t of each (paper sect. 7) and, for sweeps, fit eq. (15) and check '
                    'the central symmetry; writes CSV, markdown, JSON and PNG files.')
    analyze.add_argument('bag', help='bag directory or .mcap file')
    analyze.add_argument('--json', action='store_true', help='print the report as JSON')
    analyze.add_argument('--out', default=None, metavar='DIR', help='output directory (default <bag>_analysis)')
    analyze.add_argument('--settle', type=float, default=0.0, metavar='S',
                         help='seconds after each command change left out of the measurement')
    analyze.add_argument('--tracking-topic', default='capsubot/tracking',
                         help='tracking topic; a relative name is in --namespace (default capsubot/tracking)')
    analyze.add_argument('--schedule-topic', default='capsubot/schedule',
                         help='schedule topic; a relative name is in --namespace (default capsubot/schedule)')
    names.add_namespace_option(analyze, "analyse that robot's topics in the bag")
    analyze.add_argument('--skip-damaged', action='store_true',
                         help='fit the sweeps without the damaged stretches (by default a damaged '
                              'stretch refuses every fit: exit code 1)')
    analyze.add_argument('--no-plots', action='store_true', help='do not write PNG plots')
    analyze.add_argument('--no-model', action='store_true', help='do not compute the model curve')
    add_model_argument(analyze, 'the model curves (e.g. an identified model)')
    analyze.add_argument('--nominal-voltage', type=bounded_float(0.0, unit='V'), default=None, metavar='V',
                         help="voltage giving the model force F0, overriding the model's nominal_voltage "
                              '(12 V in Table 1)')
    analyze.set_defaults(func=_analyze)

    recover = subparsers.add_parser(
        'recover', help='make a bag whole after the recorder was killed hard',
        description='Rewrite the cut .mcap files of a bag (every message of the complete chunks '
                    'is kept) with summary and indexes, and write metadata.yaml, so ros2 bag, '
                    'rosbags and Foxglove open it.')
    recover.add_argument('bag', help='bag directory')
    recover.set_defaults(func=_recover)


def _string_array(name: str, values) -> list:
    """An override for a string-array parameter; none for an empty list (rclpy would type it
    byte[]), which leaves the parameter at its default, the empty list."""
    from rclpy.parameter import Parameter
    return [Parameter(name, Parameter.Type.STRING_ARRAY, list(values))] if values else []


def _record(args: argparse.Namespace) -> int:
    from rclpy.parameter import Parameter

    from . import recorder_node
    overrides = [
        Parameter('output', value=args.output),
        *_string_array('topics', args.topics),
        Parameter('regex', value=args.regex),
        Parameter('exclude', value=args.exclude),
        Parameter('max_bag_size', value=args.max_bag_size),
        Parameter('max_bag_duration', value=float(args.max_bag_duration)),
        Parameter('use_sim_time', value=bool(args.sim_time)),
    ]
    return recorder_node.run(args=[], parameter_overrides=overrides)


def _play(args: argparse.Namespace) -> int:
    from rclpy.parameter import Parameter

    from . import player_node
    overrides = [
        Parameter('bag', value=args.bag),
        Parameter('playback_rate', value=float(args.playback_rate)),
        Parameter('loop', value=bool(args.loop)),
        *_string_array('topics', args.topics),
        Parameter('start_offset', value=float(args.start_offset)),
        Parameter('clock', value=bool(args.clock)),
        Parameter('clock_frequency', value=float(args.clock_frequency)),
        Parameter('delay', value=float(args.delay)),
        Parameter('start_paused', value=bool(args.start_paused)),
        Parameter('replay_commands', value=bool(args.with_commands)),
    ]
    return player_node.run(args=[], parameter_overrides=overrides)


def _analyze(args: argparse.Namespace) -> int:
    import json
    import sys

    from . import analysis, rosbag2
    params = load_model_argument(args.model, 'capsubot analyze')
    if params is None:
        return 2
    if args.nominal_voltage is not None:
        params = params.replace(nominal_voltage=args.nominal_voltage)
    try:
        check = rosbag2.check_bag(args.bag)
        if check.still_open_error():
            print(f'capsubot analyze: {check.still_open_error()}', file=sys.stderr)
            return 1
        for warning in check.warnings:
            print(f'capsubot analyze: warning: {warning}', file=sys.stderr)
        report = analysis.analyze_bag(
            args.bag, args.out, settle=args.settle,
            tracking_topic=names.qualify(args.tracking_topic, args.namespace),
            schedule_topic=names.qualify(args.schedule_topic, args.namespace), plots=not args.no_plots,
            model=not args.no_model,
            params=params, namespace=args.namespace, skip_damaged=args.skip_damaged)
    except (rosbag2.BagError, ValueError, OSError) as error:
        print(f'capsubot analyze: {error}', file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2) if args.json else analysis.summary_text(report))
    if report['fits_refused']:
        from .analysis.report import stretch_numbers
        print(f'capsubot analyze: the recording is damaged: {stretch_numbers(report["damaged_stretches"])} '
              '(see "What the recording misses"); nothing was fitted across them; --skip-damaged fits '
              'without them', file=sys.stderr)
        return 1
    return 0


def _recover(args: argparse.Namespace) -> int:
    from . import rosbag2
    try:
        info = rosbag2.recover(args.bag)
    except rosbag2.BagError as error:
        print(f'capsubot recover: {error}', file=sys.stderr)
        return 1
    for file in info['recovered']:
        if file['damage']:
            print(f"{file['file']}: kept the messages before the damage: {file['damage']}")
    print(f"recovered {args.bag}: {info['message_count']} messages on "
          f"{len(info['topics_with_message_count'])} topics")
    return 0
