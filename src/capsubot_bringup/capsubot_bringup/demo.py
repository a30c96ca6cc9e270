"""`capsubot demo` (the README's `make demo`): the suite's main job.

Brings the suite up in simulated time with recording (`capsubot up` as a
child process), drives a forward / stop / backward profile on /cmd_vel,
stops the suite with SIGINT (output off, bag closed), then analyses the bag:
a table of commanded against achieved velocity per stretch and a plot of
position and velocity against time with the commands.
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import signal
import subprocess
import sys
import threading
import time

from capsubot_bringup.velocity_profile import parse_profile

DEFAULT_PROFILE = '+0.015:12,0:4,-0.015:12'


def _echo(stream, sink, ready: threading.Event) -> None:
    for line in stream:
        sink.write(line)
        sink.flush()
        if 'suite ready' in line:
            ready.set()


def run(args: argparse.Namespace, out=sys.stdout) -> int:
    """Run the demo; the exit code is non-zero if any step failed."""
    from capsubot_bringup.drive import drive_profile
    try:
        stretches = parse_profile(args.profile or DEFAULT_PROFILE)
    except ValueError as error:
        raise SystemExit(f'capsubot demo: error: --profile: {error}') from None
    from capsubot_bringup.plan import AS_FAST_AS_ALLOWED, parse_real_time_factor
    try:
        factor, pacing = parse_real_time_factor(args.real_time_factor)
    except ValueError as error:
        raise SystemExit(f'capsubot demo: error: --{error}') from None
    if pacing is None and not factor > 0:
        raise SystemExit('capsubot demo: error: --real-time-factor must be > 0 (the profile '
                         'runs on the simulated clock alongside the nodes) or max (lockstep)')
    out_dir = pathlib.Path(args.out).resolve()
    bag = out_dir / 'bag'
    if bag.exists():
        shutil.rmtree(bag)
    out_dir.mkdir(parents=True, exist_ok=True)
    command = ['capsubot', 'up', '--sim-time', '--real-time-factor',
               AS_FAST_AS_ALLOWED if pacing else str(factor), '--record', str(bag)]
    if pacing:  # lockstep: the clock waits for the demo's own drive node from the start
        command += ['--lockstep-wait-for', 'capsubot_drive']
    if args.closed_loop:
        command.append('--closed-loop')
    out.write(f'demo: starting the suite: {" ".join(command)}\n')
    started = time.monotonic()
    up = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          start_new_session=True, bufsize=1)
    ready = threading.Event()
    echo = threading.Thread(target=_echo, args=(up.stdout, out, ready), daemon=True)
    echo.start()
    try:
        # As long as `capsubot up` runs it is bringing the suite up: it reports its
        # progress and stops by itself when a node neither computes nor prints.
        while not ready.wait(0.2):
            if up.poll() is not None:
                out.write('demo: the suite did not come up\n')
                return 1
        out.write(f'demo: driving {args.profile or DEFAULT_PROFILE} (m/s : simulated s)\n')
        drive_code = drive_profile(stretches, sim_time=True, rate=10.0, out=out,
                                   wait_for=['controller_node', 'recorder'])
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
        try:
            up_code = up.wait(timeout=90)
        except subprocess.TimeoutExpired:
            up.kill()
            up_code = up.wait()
        echo.join(timeout=5)
    if drive_code != 0 or up_code != 0:
        out.write(f'demo: drive exited {drive_code}, capsubot up exited {up_code}\n')
        return 1
    from capsubot_bag.analysis import command_tracking_report
    report = command_tracking_report(bag, out_dir, settle=args.settle)
    out.write('\n' + report.markdown + '\n')
    out.write(f'demo: finished in {time.monotonic() - started:.0f} s wall time\n')
    out.write(f'demo: bag   {bag}\n')
    for path in report.files:
        out.write(f'demo: wrote {path}\n')
    if report.damaged:
        out.write(f'demo: the recording is damaged: stretch(es) {", ".join(map(str, report.damaged))} '
                  'could not be measured (see the damaged column; capsubot analyze says what is missing)\n')
        return 1
    return 0
