"""`capsubot up --robots FILE`: one suite per robot of a lab with several rails (no rclpy).

The file is a YAML list of robots (or a mapping with a `robots:` list):

    robots:
      - namespace: /rail1
        backend: scpi
        resource: TCPIP::192.0.2.10::5025::SOCKET
        channel: 1
        model: rail1_model.yaml
        record: runs/rail1
      - namespace: /rail2
        backend: scpi
        resource: TCPIP::192.0.2.10::5025::SOCKET
        channel: 2

Keys of a robot: namespace (required), backend (sim|scpi, default sim),
resource, channel, model, map, params, record, closed_loop. Each robot is
checked as `capsubot up` checks its options (the error names the robot and
the key); namespaces must differ; robots on the same resource drive
different channels of one supply and get `shared_instrument` (README
"Several robots"). With --sim-time the first robot's simulator owns /clock
and the others follow it.

Every robot runs as a `capsubot up --namespace NS ...` child, all started
at once (a follower's simulator waits for the owner's first /clock), its
output prefixed with the namespace; the robots count as ready when every
suite is. Ctrl-C, SIGTERM or a suite that ends stops them all, the last
in the file first (the clock owner last), each in its own safe order.
"""
from __future__ import annotations

import pathlib
import signal
import sys
import time
from dataclasses import dataclass

from capsubot_bringup.plan import UpOptions
from capsubot_common.signals import STOP_SIGNALS, StopFlag

KEYS = ('namespace', 'backend', 'resource', 'channel', 'model', 'map', 'params', 'record',
        'closed_loop')
SUITE_OPTIONS = {'backend': 'sim', 'resource': '', 'params': None, 'record': None,
                 'map_file': '', 'model_file': '', 'sim_model_file': '', 'closed_loop': None,
                 'namespace': '/', 'follow_clock': False, 'channel': None, 'shared_instrument': False,
                 'tracker': None, 'camera_sim': False}
READY_LINE = 'suite ready'
READY_TIMEOUT = 300.0  # s for one robot's suite to be ready (it reports its own stalls)
STOP_TIMEOUT = 60.0  # s for one robot's suite to stop in its own order


@dataclass(frozen=True)
class Robot:
    """One robot: its name (the namespace without '/') and the suite's options."""

    name: str
    options: UpOptions

    def arguments(self) -> list[str]:
        """The `capsubot up` arguments of this robot's suite."""
        o = self.options
        args = ['up', '--namespace', o.namespace, '--backend', o.backend]
        for flag, value in (('--resource', o.resource), ('--params', o.params_file),
                            ('--record', o.record), ('--map', o.map_file),
                            ('--model', o.model_file)):
            if value:
                args += [flag, str(value)]
        if o.channel is not None:
            args += ['--channel', str(o.channel)]
        if o.shared_instrument:
            args.append('--shared-instrument')
        if o.closed_loop:
            args.append('--closed-loop')
        if o.sim_time:
            args += ['--sim-time', '--real-time-factor', repr(o.real_time_factor)]
        if o.follow_clock:
            args.append('--follow-clock')
        return args


def load_robots(path: str, args=None) -> list[Robot]:
    """The robots of the file; ValueError naming the robot and the key when one is wrong.

    `args`: the `capsubot up` arguments (only --sim-time and --real-time-factor apply to
    every robot; any other suite option is refused, it belongs in the file)."""
    import yaml
    sim_time = bool(getattr(args, 'sim_time', False))
    real_time_factor = float(getattr(args, 'real_time_factor', 1.0))
    if args is not None:
        given = [name for name, default in SUITE_OPTIONS.items()
                 if getattr(args, name, default) != default]
        if given:
            raise ValueError(f'--robots {path}: {", ".join("--" + g.replace("_", "-") for g in given)}'
                             ' apply to one suite: give them per robot in the file')
    file = pathlib.Path(path)
    try:
        content = yaml.safe_load(file.read_text())
    except OSError as error:
        raise ValueError(f'--robots {path}: cannot be read ({error.strerror})') from None
    except yaml.YAMLError as error:
        raise ValueError(f'--robots {path}: not valid YAML ({error})') from None
    if isinstance(content, dict) and set(content) == {'robots'}:
        content = content['robots']
    if not isinstance(content, list) or not content:
        raise ValueError(f'--robots {path}: expected a list of robots (or "robots:" with one), '
                         'each a mapping with at least "namespace:"')
    robots: list[Robot] = []
    for index, entry in enumerate(content, start=1):
        where = f'--robots {path}: robot {index}'
        if not isinstance(entry, dict) or 'namespace' not in entry:
            raise ValueError(f'{where}: expected a mapping with "namespace:" (and {", ".join(KEYS[1:])})')
        unknown = sorted(set(entry) - set(KEYS))
        if unknown:
            raise ValueError(f'{where} ({entry["namespace"]}): unknown key(s) {unknown}; '
                             f'known: {", ".join(KEYS)}')
        closed_loop = entry.get('closed_loop')
        if closed_loop is not None and not isinstance(closed_loop, bool):
            raise ValueError(f'{where}: closed_loop must be true or false, got {closed_loop!r}')
        channel = entry.get('channel')
        if channel is not None and (isinstance(channel, bool) or not isinstance(channel, int)):
            raise ValueError(f'{where}: channel must be a whole number 1..4, got {channel!r}')
        try:
            options = UpOptions(
                backend=str(entry.get('backend', 'sim')), resource=str(entry.get('resource', '') or ''),
                params_file=_path(entry.get('params'), file), record=_path(entry.get('record'), file),
                sim_time=sim_time, real_time_factor=real_time_factor,
                map_file=_path(entry.get('map'), file) or '', closed_loop=closed_loop,
                model_file=_path(entry.get('model'), file) or '',
                namespace=str(entry['namespace']), follow_clock=sim_time and index > 1,
                channel=channel)
        except ValueError as error:
            raise ValueError(f'{where} ({entry["namespace"]}): {error}') from None
        robots.append(Robot(options.namespace.strip('/').replace('/', '_'), options))
    _check_together(robots, path)
    return _share_instruments(robots)


def _path(value, file: pathlib.Path) -> str | None:
    """A path of the file, relative to the file's folder."""
    if value in (None, ''):
        return None
    path = pathlib.Path(str(value)).expanduser()
    return str(path if path.is_absolute() else (file.parent / path).resolve())


def _check_together(robots: list[Robot], path: str) -> None:
    namespaces = [r.options.namespace for r in robots]
    repeated = sorted({n for n in namespaces if namespaces.count(n) > 1})
    if repeated:
        raise ValueError(f'--robots {path}: namespace(s) {repeated} given more than once')
    if '/' in namespaces and len(robots) > 1:
        raise ValueError(f'--robots {path}: with several robots each needs a namespace of its '
                         'own (the root namespace "/" would record every robot)')
    records = [r.options.record for r in robots if r.options.record]
    if len(set(records)) != len(records):
        raise ValueError(f'--robots {path}: two robots record to the same bag')
    by_resource: dict[str, list[Robot]] = {}
    for robot in robots:
        if robot.options.backend == 'scpi':
            by_resource.setdefault(robot.options.resource, []).append(robot)
    for resource, sharing in by_resource.items():
        if len(sharing) < 2:
            continue
        channels = [r.options.channel for r in sharing]
        if None in channels or len(set(channels)) != len(channels):
            raise ValueError(f'--robots {path}: robots {", ".join(r.options.namespace for r in sharing)} '
                             f'share {resource}: give each a channel of its own (got {channels})')


def _share_instruments(robots: list[Robot]) -> list[Robot]:
    """Robots on the same resource drive channels of one supply: shared_instrument."""
    from dataclasses import replace
    resources = [r.options.resource for r in robots if r.options.backend == 'scpi']
    return [replace(r, options=replace(r.options, shared_instrument=True))
            if r.options.backend == 'scpi' and resources.count(r.options.resource) > 1 else r
            for r in robots]


def run(robots: list[Robot], out=sys.stdout) -> int:
    """Start each robot's suite once the previous one is ready; stop them all (the last
    started first) on Ctrl-C / SIGTERM / SIGHUP or when one ends; the exit code."""
    from capsubot_bringup.supervisor import Supervisor, write_safely
    stop = StopFlag()
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: stop.set())
    supervisor = Supervisor(out)
    executable = [sys.executable, '-m', 'capsubot_bringup.cli']

    def say(text: str) -> None:
        write_safely(out, f'[robots] {text}\n')

    failed = None
    try:
        children = {robot.options.namespace: supervisor.start(robot.name,
                                                              [*executable, *robot.arguments()])
                    for robot in robots}
        deadline = time.monotonic() + READY_TIMEOUT
        waiting = dict(children)
        while waiting and not (failed or stop.is_set()):
            for namespace, child in list(waiting.items()):
                if any(READY_LINE in line for line in child.lines):
                    del waiting[namespace]
                    say(f'{namespace} ready')
            failed = supervisor.first_unexpected_exit()
            if waiting and time.monotonic() > deadline:
                say(f'{", ".join(waiting)} not ready after {READY_TIMEOUT:.0f} s; stopping')
                failed = True
            time.sleep(0.1)
        if not (failed or stop.is_set()):
            say(f'{len(robots)} robots ready (Ctrl-C stops them all)')
            failed = supervisor.watch(stop.is_set)
        if failed and failed is not True:
            say(f'the suite of {failed.name} ended (exit code {failed.returncode}); stopping all')
    finally:
        order = [r.name for r in reversed(robots)]
        codes = supervisor.stop(order, timeout=STOP_TIMEOUT)
        say('stopped (exit codes): ' + ', '.join(f'{name} {code}' for name, code in codes.items()))
    return 1 if failed or any(code not in (0, None) for code in codes.values()) else 0
