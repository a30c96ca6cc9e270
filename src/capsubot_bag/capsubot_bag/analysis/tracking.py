"""Velocity commands against the achieved velocity (capsubot demo): per stretch of constant command,
commanded and measured x_t / t, its uncertainty and the error.

The stretches are those of `capsubot analyze` (stretches.split_stretches, one measurement per
bag); this table shows the stretches of a velocity command with the columns a driver asks for.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

from capsubot_common import names

from .. import rosbag2
from .loading import TRACKING_TOPIC, load_recording
from .plots import plot_tracking
from .report import default_output_dir
from .stretches import split_stretches
from .tables import csv_text, json_safe, markdown_table

TRACKING_COLUMNS = ('stretch', 'start_s', 'end_s', 'ended_by', 'commanded_m_s', 'velocity_m_s',
                    'velocity_uncertainty_m_s', 'slope_m_s', 'error_m_s', 'relative_error', 'period_s',
                    'duty', 'damaged', 'flags')
"""The columns of the tracking table: the stretch rows of the analysis, as a driver reads them."""


@dataclasses.dataclass
class TrackingReport:
    """Commanded (the velocity command, m/s) against measured velocity per stretch of constant command.

    rows: table rows (SI); markdown: the table; damaged: the numbers of the damaged stretches
    (not measured); files: paths written; as_dict(): JSON form.
    """

    bag: str
    settle: float
    rows: list
    markdown: str
    damaged: list
    files: list

    def as_dict(self) -> dict:
        return json_safe({'bag': self.bag, 'settle_s': self.settle, 'rows': self.rows,
                           'damaged_stretches': self.damaged, 'files': self.files})


def command_tracking_report(bag, out_dir=None, settle: float = 0.0, tracking_topic: str = TRACKING_TOPIC,
                            plots: bool = True, namespace: str = names.ROOT) -> TrackingReport:
    """Per stretch of constant velocity command: commanded, measured x_t/t (after `settle` s),
    its uncertainty and the least-squares slope; writes tracking.csv/.md/.json and a PNG.

    Raises BagError when the bag has no velocity command (controller status or cmd_vel)."""
    recording = load_recording(bag, tracking_topic, namespace=namespace)
    if not recording.velocity_commands:
        raise rosbag2.BagError(f'{bag} has no velocity command (no message on '
                               f'{recording.topics.controller_status} or {recording.topics.cmd_vel})')
    stretches = [s for s in split_stretches(recording, settle) if math.isfinite(s.commanded)]
    rows = [{key: stretch.row()[key] for key in TRACKING_COLUMNS} for stretch in stretches]
    out = pathlib.Path(out_dir) if out_dir is not None else default_output_dir(bag)
    out.mkdir(parents=True, exist_ok=True)
    markdown = markdown_table(rows)
    files = [str(out / 'tracking.csv'), str(out / 'tracking.md'), str(out / 'tracking.json')]
    (out / 'tracking.csv').write_text(csv_text(rows), encoding='utf-8')
    (out / 'tracking.md').write_text(markdown, encoding='utf-8')
    report = TrackingReport(str(bag), settle, rows, markdown, [s.index for s in stretches if s.damaged], files)
    if plots and rows:
        plot_tracking(recording.time, recording.housing, rows, out / 'tracking.png')
        files.append(str(out / 'tracking.png'))
    (out / 'tracking.json').write_text(json.dumps(report.as_dict(), indent=2), encoding='utf-8')
    return report
