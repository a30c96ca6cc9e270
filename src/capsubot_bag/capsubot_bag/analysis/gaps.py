"""Where in a recorded stream messages are missing, from sequence numbers (no rclpy).

Two numberings locate a loss: the driver's own count in every VoltageSchedule (`sequence`,
+1 per schedule), and the publisher's publication sequence number, which the recorder
stores with each message (the MCAP message's `sequence`; 0 where the recorder did not,
as rosbag2 does not). A gap is the run of numbers between two messages that arrived:
what was published then is unknown. With one publisher per topic (the suite's topics)
the numbers are unique and the gaps exact; where numbers repeat (a publisher restarted, or
one after another) a number not above the last begins a new run and only the jumps within
a run are gaps (two publishers at once would show false gaps: such a stream cannot be
told apart anyway).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence


@dataclasses.dataclass(frozen=True)
class Gap:
    """Messages of `topic` that are not in the recording: `missing` of them, numbered from
    `first_missing`, published between the messages at `after_s` and `before_s` (s, the
    stream's own times: header stamps, or log times where the message has no header)."""

    topic: str
    after_s: float
    before_s: float
    missing: int
    first_missing: int

    def numbers(self) -> str:
        """The missing numbers as text ('6' or '6-8')."""
        last = self.first_missing + self.missing - 1
        return str(self.first_missing) if self.missing == 1 else f'{self.first_missing}-{last}'

    def text(self) -> str:
        plural = 's' if self.missing > 1 else ''
        return (f'{self.missing} message{plural} of {self.topic} missing (number{plural} '
                f'{self.numbers()}, between {self.after_s:.3f} and {self.before_s:.3f} s)')

    def as_dict(self) -> dict:
        return {'topic': self.topic, 'after_s': self.after_s, 'before_s': self.before_s,
                'missing': self.missing, 'numbers': self.numbers()}


def sequence_gaps(topic: str, messages: Sequence[tuple[float, int]]) -> list[Gap]:
    """The gaps in a stream of (time s, sequence number) in recording order; [] when the
    stream has no numbers (all 0)."""
    numbered = [(t, n) for t, n in messages if n > 0]
    if not numbered:
        return []
    numbers = [n for _, n in numbered]
    if len(set(numbers)) == len(numbers):
        ordered = sorted(numbered, key=lambda item: item[1])
        return [Gap(topic, before[0], after[0], after[1] - before[1] - 1, before[1] + 1)
                for before, after in zip(ordered, ordered[1:], strict=False) if after[1] > before[1] + 1]
    gaps = []
    last_t, last = numbered[0]
    for t, number in numbered[1:]:
        if number > last + 1:
            gaps.append(Gap(topic, last_t, t, number - last - 1, last + 1))
        last_t, last = t, number
    return gaps
