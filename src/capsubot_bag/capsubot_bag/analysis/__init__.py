"""Analysis of recordings as in the paper's sect. 7 (no rclpy).

From the tracking topic (capsubot_msgs/Tracking: housing and core positions, m,
stamped with the exposure time) and the applied schedules
(capsubot_msgs/VoltageSchedule: from `start_time` on, `period` s, `duty`,
`amplitude` V, `output_enabled`), the recording is cut into stretches of
constant command, each with its average velocity (`stretches`); sweeps give the
curves V(tau) or V(T), fitted by eq. (15) and checked for central symmetry
(`sweeps`); `health` says what the recording misses (stamp gaps, the recorder's
drops); `tracking` compares velocity commands with the achieved velocity
(capsubot demo). `report` runs the whole analysis of a bag and writes its
tables (`tables`) and figures (`plots`). `loading` decodes the bag with its own
schemas, so bags from `ros2 bag record` work too.
"""
from .report import analyze_bag, summary_text
from .tracking import command_tracking_report

__all__ = ['analyze_bag', 'command_tracking_report', 'summary_text']
