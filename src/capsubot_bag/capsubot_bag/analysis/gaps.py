"""Where in a recorded stream messages are missing, from sequence numbers (no rclpy).

Two numberings locate a loss: the driver's own count in every VoltageSchedule (`sequence`,
+1 per schedule), and the publisher's publication sequence number, which the recorder
stores with each message (the MCAP message's `sequence`; 0 where the recorder did not,
as rosbag2 does not). A gap is the run of numbers between two messages that arrived:
what was published then is unknown. Each number extends the run whose last number is the
largest below it, as the recorder counts its losses (capsubot_bag.recording.
PublisherSequences), so what the numbers locate and what the recorder counted agree: exact
for one publisher per topic (the suite's topics), an estimate with several at once.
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
    stream has no numbers (all 0). A number that arrives after its successors (a message
    re-sent after a loss, recorded by its later reception) fills its place in a gap."""
    gaps: list[Gap] = []
    runs: list[tuple[float, int]] = []  # (time, number) of the last message of each run
    for t, number in messages:
        if number <= 0:
            continue
        hole = next((g for g in gaps if g.first_missing <= number < g.first_missing + g.missing), None)
        if hole is not None:
            gaps.remove(hole)
            before = number - hole.first_missing
            after = hole.missing - before - 1
            if before:
                gaps.append(dataclasses.replace(hole, before_s=t, missing=before))
            if after:
                gaps.append(dataclasses.replace(hole, after_s=t, missing=after, first_missing=number + 1))
            continue
        below = [index for index, (_, last) in enumerate(runs) if last < number]
        if not below:
            runs.append((t, number))
            continue
        best = max(below, key=lambda index: runs[index][1])
        last_t, last = runs[best]
        if number > last + 1:
            gaps.append(Gap(topic, last_t, t, number - last - 1, last + 1))
        runs[best] = (t, number)
    return sorted(gaps, key=lambda g: (g.after_s, g.first_missing))
