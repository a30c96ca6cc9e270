"""Velocity commands against the achieved velocity (capsubot demo): per stretch of constant command,
commanded and measured x_t / t, its uncertainty and the error."""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from collections.abc import Sequence

import numpy as np

from capsubot_common import names

from .. import rosbag2
from .loading import SCHEDULE_TOPIC, TRACKING_TOPIC, decoded_messages, stamp_seconds
from .plots import plot_tracking
from .report import default_output_dir
from .stretches import measure_velocity
from .tables import csv_text, json_safe, markdown_table

CMD_VEL_TOPIC = names.qualify(names.CMD_VEL)
CONTROLLER_STATUS_TOPIC = names.qualify(names.CONTROLLER_STATUS)


@dataclasses.dataclass
class TrackingReport:
    """Commanded (/cmd_vel linear.x) against measured velocity per stretch of constant command.

    rows: table rows (SI); markdown: the table; files: paths written; as_dict(): JSON form.
    """

    bag: str
    settle: float
    rows: list
    markdown: str
    files: list

    def as_dict(self) -> dict:
        return json_safe({'bag': self.bag, 'settle_s': self.settle, 'rows': self.rows,
                           'files': self.files})


def velocity_commands(path, topic: str = CMD_VEL_TOPIC,
                      status_topic: str = CONTROLLER_STATUS_TOPIC) -> list[tuple[float, float]]:
    """(s, m/s) of each change of the velocity command, repeats of the same value merged.

    From the controller's status when the bag has it: its header stamp says when
    the controller took the command (the recorder's log time is when a message
    reached the recorder, which under load can be a DDS repair later: seconds).
    Without a controller, from /cmd_vel: Twist has no stamp, so its log time
    (simulated time when it recorded with use_sim_time, the clock of the
    tracking stamps).
    """
    commands: list[tuple[float, float]] = []
    statuses = sorted((stamp_seconds(m.header.stamp), float(m.commanded_velocity))
                      for _, _, m in decoded_messages(path, [status_topic]))
    if statuses:
        changes = [(t, value) for t, value in statuses if math.isfinite(value)]
    else:
        changes = [(log_time * 1e-9, float(m.linear.x))
                   for _, log_time, m in decoded_messages(path, [topic])]
    for t, value in changes:
        if commands and commands[-1][1] == value:
            continue
        commands.append((t, value))
    return commands


def output_changes(path, topic: str = SCHEDULE_TOPIC) -> list[tuple[float, bool, str]]:
    """(start s, output_enabled, reason) of every schedule in the bag, in start order (none if absent)."""
    return sorted((stamp_seconds(m.start_time), bool(m.output_enabled), str(m.reason))
                  for _, _, m in decoded_messages(path, [topic]))


@dataclasses.dataclass(frozen=True)
class CommandStretch:
    """A stretch of one velocity command: [start, end] (s) and what ended it."""

    start: float
    end: float
    commanded: float
    ended_by: str


def command_stretches(commands: Sequence[tuple[float, float]],
                      schedules: Sequence[tuple[float, bool, str]],
                      last_sample: float) -> list[CommandStretch]:
    """Cut the time into stretches of constant velocity command (s, m/s).

    A stretch ends at the next command, or earlier where the output went off
    for good: for a moving command, at the first output-off after the last
    output-on of the stretch (a watchdog or fault the output came back from is
    part of the stretch; a stretch in which the output never came on keeps its
    whole length, so a command the suite did not follow shows as such); for
    the final stop command, at the output-off that closed the run (deactivate,
    shutdown). Only a stretch that nothing ended runs to the last tracking
    sample, and says so ('end of recording').
    """
    stretches = []
    for index, (start, commanded) in enumerate(commands):
        following = commands[index + 1][0] if index + 1 < len(commands) else math.inf
        inside = [(t, on, reason) for t, on, reason in schedules if start < t < following]
        end, ended_by = following, 'next command'
        if commanded != 0.0:
            last_on = max((t for t, on, _ in inside if on), default=None)
            if last_on is not None:
                off = next(((t, reason) for t, on, reason in inside if not on and t > last_on), None)
                if off is not None:
                    end, ended_by = off[0], f'output off ({off[1]})'
        elif following == math.inf:
            off = next(((t, reason) for t, on, reason in inside if not on and reason != 'stop'),
                       None)
            if off is not None:
                end, ended_by = off[0], f'output off ({off[1]})'
        if end == math.inf:  # nothing ended it
            end, ended_by = last_sample, 'end of recording'
        elif end > last_sample:  # ended after the last sample: measured up to that sample
            end = last_sample
        if end > start:
            stretches.append(CommandStretch(start, end, commanded, ended_by))
    return stretches


def command_tracking_report(bag, out_dir=None, settle: float = 0.0, cmd_topic: str = CMD_VEL_TOPIC,
                            tracking_topic: str = TRACKING_TOPIC, plots: bool = True,
                            status_topic: str = CONTROLLER_STATUS_TOPIC) -> TrackingReport:
    """Per stretch of constant velocity command: commanded, measured x_t/t (after `settle` s),
    its uncertainty and the least-squares slope; writes tracking.csv/.md/.json and a PNG.

    Stretches end as command_stretches() says (never at the end of the bag while
    a command or an output-off ends them)."""
    if not settle >= 0.0:
        raise ValueError(f'settle {settle} must be >= 0 s')
    samples = [(stamp_seconds(m.header.stamp), m.housing)
               for _, _, m in decoded_messages(bag, [tracking_topic])]
    if not samples:
        raise rosbag2.BagError(f'{bag} has no message on {tracking_topic}')
    commands = velocity_commands(bag, cmd_topic, status_topic)
    if not commands:
        raise rosbag2.BagError(f'{bag} has no message on {cmd_topic}')
    data = np.array(sorted(samples), dtype=float)
    time_s, housing = data[:, 0], data[:, 1]
    rows: list[dict] = []
    for stretch in command_stretches(commands, output_changes(bag), float(time_s[-1])):
        estimate = measure_velocity(time_s, housing, stretch.start + settle, stretch.end, None)
        measured = estimate.velocity if estimate else math.nan
        commanded = stretch.commanded
        rows.append({
            'stretch': len(rows), 'start_s': stretch.start, 'end_s': stretch.end,
            'ended_by': stretch.ended_by, 'commanded_m_s': commanded, 'measured_m_s': measured,
            'uncertainty_m_s': estimate.velocity_uncertainty if estimate else math.nan,
            'slope_m_s': estimate.slope if estimate else math.nan,
            'error_m_s': measured - commanded,
            'relative_error': (measured - commanded) / commanded if commanded else math.nan,
        })
    out = pathlib.Path(out_dir) if out_dir is not None else default_output_dir(bag)
    out.mkdir(parents=True, exist_ok=True)
    markdown = markdown_table(rows)
    files = [str(out / 'tracking.csv'), str(out / 'tracking.md'), str(out / 'tracking.json')]
    (out / 'tracking.csv').write_text(csv_text(rows), encoding='utf-8')
    (out / 'tracking.md').write_text(markdown, encoding='utf-8')
    report = TrackingReport(str(bag), settle, rows, markdown, files)
    if plots and rows:
        plot_tracking(time_s, housing, rows, out / 'tracking.png')
        files.append(str(out / 'tracking.png'))
    (out / 'tracking.json').write_text(json.dumps(report.as_dict(), indent=2), encoding='utf-8')
    return report
