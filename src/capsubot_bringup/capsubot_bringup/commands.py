"""Subcommands of capsubot_bringup: `up`, `drive`, `demo` and `prepare`."""
from __future__ import annotations

import argparse

from capsubot_common.names import add_namespace_option


def add_subcommands(subparsers) -> None:
    """Register `capsubot up`, `capsubot drive`, `capsubot demo` and `capsubot prepare`."""
    up = subparsers.add_parser(
        'up', help='start the whole suite (simulator or supply, driver, controller, recorder)',
        description='Start the suite as separate processes, activate the driver, and stop '
                    'everything in order on Ctrl-C (supply output off, recording closed).')
    up.add_argument('--backend', choices=('sim', 'scpi'), default='sim',
                    help='sim: the simulator node stands in for supply and robot; '
                         'scpi: a real programmable supply (default: sim)')
    up.add_argument('--resource', default='',
                    help='VISA resource of the supply, e.g. TCPIP::192.0.2.10::5025::SOCKET')
    up.add_argument('--params', metavar='FILE',
                    help='ROS parameter YAML with per-node sections, applied over the defaults')
    up.add_argument('--record', metavar='BAG', help='record every topic to this rosbag2 MCAP dir')
    up.add_argument('--sim-time', action='store_true',
                    help='simulated time: the simulator publishes /clock, all nodes follow it')
    up.add_argument('--real-time-factor', default='1.0', metavar='R',
                    help='with --sim-time: simulated seconds per wall second, 0 = as fast '
                         'as possible (default 1); max = lockstep as fast as the nodes allow')
    up.add_argument('--pacing', choices=('wall', 'lockstep'), default=None,
                    help='with --sim-time: wall = the clock runs at the factor and waits for '
                         'nobody; lockstep = it also waits for every node, so a run does not '
                         'depend on how busy the machine is, the factor its upper bound '
                         '(default: wall, lockstep with --real-time-factor max)')
    up.add_argument('--lockstep-wait-for', action='append', default=[], metavar='NODE',
                    help='lockstep: the simulator also waits for this node from the start '
                         '(repeatable), e.g. capsubot_drive, so that a run repeats exactly')
    up.add_argument('--map', dest='map_file', default='', metavar='FILE',
                    help='velocity map for the controller (default: the controller builds '
                         'and caches one)')
    up.add_argument('--model', dest='model_file', default='', metavar='FILE',
                    help='model file of the robot (capsubot identify --out): model_file of the '
                         'controller, and of the simulator with the sim backend unless --sim-model')
    up.add_argument('--sim-model', dest='sim_model_file', default='', metavar='FILE',
                    help='sim backend: the robot the simulator plays (a model file, e.g. a '
                         '"prototype" that differs from Table 1), while --model and --map say what '
                         'the controller believes (default: --model)')
    up.add_argument('--closed-loop', action='store_true', default=None,
                    help='correct the map with the velocity measured from tracking '
                         '(default: the parameter files\' closed_loop)')
    up.add_argument('--channel', type=int, default=None, metavar='N',
                    help='scpi backend: the supply output channel (default: the parameter files\')')
    up.add_argument('--shared-instrument', action='store_true',
                    help='scpi backend: other suites drive other channels of the same supply '
                         '(README "Several robots")')
    up.add_argument('--tracker', nargs='?', const='', default=None, metavar='FILE',
                    help='start tracker_node (markers filmed on the rail -> capsubot/tracking, which '
                         '--closed-loop then uses) with this parameter file (a tracker_node section: '
                         'source, rail_calibration, markers...; without FILE the installed tracker.yaml); '
                         'with the sim backend only beside --camera-sim')
    up.add_argument('--camera-sim', action='store_true',
                    help='sim backend: film the simulated robot (camera_sim_node -> image_raw) and '
                         'track it (tracker_node -> capsubot/tracking); the simulator\'s own tracking '
                         'goes to capsubot/sim_tracking')
    up.add_argument('--robots', metavar='FILE', default=None,
                    help='YAML list of robots (namespace, backend, resource, channel, model, ...): '
                         'one suite each, all started together, the first owning the clock '
                         'with --sim-time; the other suite options are refused with it')
    up.add_argument('--follow-clock', action='store_true',
                    help='with --sim-time: follow the /clock of a suite already running on this '
                         'domain (another robot, another namespace) instead of publishing a second '
                         'one; --real-time-factor then says how fast that clock runs (for timings)')
    add_namespace_option(up, 'every node under NS (-r __ns:=NS), its recorder records NS\'s '
                             'topics and the global ones')
    up.set_defaults(func=_run_up)

    drive = subparsers.add_parser(
        'drive', help='send velocity commands on /cmd_vel from a profile or the keyboard',
        description='Publish geometry_msgs/Twist on /cmd_vel (linear.x, m/s).')
    source = drive.add_mutually_exclusive_group(required=True)
    source.add_argument('--profile', metavar='V:T,...',
                        help='stretches of velocity (m/s) and duration (s), '
                             'e.g. +0.02:10,0:3,-0.02:10')
    source.add_argument('--keys', action='store_true', help='drive with the keyboard')
    drive.add_argument('--step', type=float, default=0.002,
                       help='--keys: velocity change per key press, m/s (default 0.002)')
    drive.add_argument('--rate', type=float, default=10.0,
                       help='publishing rate, Hz (default 10)')
    drive.add_argument('--sim-time', action='store_true',
                       help='durations in simulated seconds (follow /clock)')
    drive.add_argument('--wait-for', action='append', default=[], metavar='NODE',
                       help='--profile: start once this node subscribes to /cmd_vel (repeatable; '
                            'default: the controller, the node that publishes capsubot/'
                            'controller_status, and a recorder running in the namespace)')
    add_namespace_option(drive, 'the robot to drive: publish NS/cmd_vel')
    drive.set_defaults(func=_run_drive)

    demo = subparsers.add_parser(
        'demo', help='the main job: suite in simulated time, a velocity profile, recorded and '
                     'analysed',
        description='Bring the suite up in simulated time with recording, drive a forward / '
                    'stop / backward profile, stop the suite, analyse the bag: a table of '
                    'commanded against achieved velocity per stretch and a plot.')
    demo.add_argument('--out', default='demo_output', help='output directory (default demo_output)')
    demo.add_argument('--profile', default=None,
                      help='velocity profile V:T,... (default: forward, stop, backward at about '
                           'half the fastest speed)')
    demo.add_argument('--real-time-factor', default='2.0',
                      help='simulated seconds per wall second (default 2: faster runs leave '
                           'the nodes too little CPU on a 2-core machine to keep up); max: '
                           'lockstep, as fast as the nodes allow, the same result on a busy '
                           'machine')
    demo.add_argument('--closed-loop', action='store_true', help='closed-loop controller')
    demo.add_argument('--settle', type=float, default=3.0,
                      help='seconds excluded at the start of each stretch (default 3)')
    demo.set_defaults(func=_run_demo)

    prepare = subparsers.add_parser(
        'prepare', help='compile the model kernels and build the default velocity map (make '
                        'setup runs it)',
        description='Fill the caches the nodes load at start: the numba-compiled model kernels '
                    '($NUMBA_CACHE_DIR, else <cache>/numba) and the default velocity map '
                    '(<cache>/maps; <cache> is $CAPSUBOT_CACHE_DIR, else '
                    '$XDG_CACHE_HOME/capsubot, else ~/.cache/capsubot). Returns at once when '
                    'they are ready for the installed model sources.')
    prepare.add_argument('--force', action='store_true',
                         help='run the kernels and load or build the map even when the stamp '
                              'says they are ready')
    prepare.set_defaults(func=_run_prepare)


def _positive(value: float, name: str) -> None:
    if not value > 0:
        raise SystemExit(f'capsubot: error: {name} must be > 0, got {value}')


def _run_up(args: argparse.Namespace) -> int:
    from capsubot_bringup import up
    from capsubot_bringup.plan import UpOptions, parse_real_time_factor
    try:
        args.real_time_factor, implied_pacing = parse_real_time_factor(args.real_time_factor)
    except ValueError as error:
        raise SystemExit(f'capsubot up: error: --{error}'.replace('--real_time_factor',
                                                                   '--real-time-factor')) from None
    if implied_pacing and args.pacing == 'wall':
        raise SystemExit('capsubot up: error: --real-time-factor max is lockstep; it cannot go '
                         'with --pacing wall')
    pacing = implied_pacing or args.pacing or 'wall'
    if args.robots:
        if pacing != 'wall':
            raise SystemExit('capsubot up: error: --robots: lockstep pacing with several '
                             'robots is not supported yet (each follower would run beside it)')
        from capsubot_bringup import robots
        try:
            specs = robots.load_robots(args.robots, args)
        except ValueError as error:
            raise SystemExit(f'capsubot up: error: {error}') from None
        return robots.run(specs)
    try:
        options = UpOptions(backend=args.backend, resource=args.resource,
                            params_file=args.params, record=args.record, sim_time=args.sim_time,
                            real_time_factor=args.real_time_factor, map_file=args.map_file,
                            closed_loop=args.closed_loop, model_file=args.model_file,
                            sim_model_file=args.sim_model_file,
                            namespace=args.namespace, follow_clock=args.follow_clock,
                            channel=args.channel, shared_instrument=args.shared_instrument,
                            tracker=args.tracker, camera_sim=args.camera_sim,
                            pacing=pacing, lockstep_wait_for=tuple(args.lockstep_wait_for))
    except ValueError as error:
        raise SystemExit(f'capsubot up: error: {error}') from None
    return up.run(options)


def _run_drive(args: argparse.Namespace) -> int:
    from capsubot_bringup import drive
    from capsubot_bringup.velocity_profile import parse_profile
    _positive(args.rate, '--rate')
    if args.keys:
        _positive(args.step, '--step')
        return drive.drive_keys(args.step, args.rate, args.sim_time, namespace=args.namespace)
    try:
        stretches = parse_profile(args.profile)
    except ValueError as error:
        raise SystemExit(f'capsubot drive: error: --profile: {error}') from None
    return drive.drive_profile(stretches, args.sim_time, args.rate, wait_for=args.wait_for,
                               namespace=args.namespace)


def _run_demo(args: argparse.Namespace) -> int:
    from capsubot_bringup import demo
    return demo.run(args)


def _run_prepare(args: argparse.Namespace) -> int:
    from capsubot_bringup import prepare
    return prepare.run(force=args.force)
