"""Following the driver's verdict from the commander's side (no rclpy): `capsubot sweep`, `drive`
and `pwm` watch capsubot/supply_state while they command, and stop with the step that was lost.

driver_node says in every supply_state what the output does (`state`: 'active' while it
drives; 'fault' once latched off, 'inactive' once deactivated), the stop reason, and
about the latest PWM command it received (`last_command_stamp`, echoed from the
command's header) whether it was rejected (`last_rejection`). A `VerdictFollower` is told
which commands a tool sent for which step of its experiment and is shown each
supply_state; it says when the experiment lost a step: the driver left its active state
(a latch, a deactivation), or rejected one of the tool's commands.
"""
from __future__ import annotations

import dataclasses

from capsubot_common import names

ACTIVE = 'active'
"""supply_state.state while the driver drives the output."""


def rearm_command(namespace: str = names.ROOT) -> str:
    """The command that re-arms a driver whose output latched off (it needs no ros2cli)."""
    return 'capsubot driver activate' + (f' --namespace {namespace}' if namespace != names.ROOT else '')


def stamp_key(stamp) -> tuple[int, int]:
    """A builtin_interfaces/Time as a hashable (sec, nanosec)."""
    return int(stamp.sec), int(stamp.nanosec)


@dataclasses.dataclass(frozen=True)
class Loss:
    """A step the experiment lost: its label, and the driver's reason."""

    step: str
    reason: str

    def text(self, namespace: str = names.ROOT) -> str:
        hint = f'; re-arm it with `{rearm_command(namespace)}`' if self.latched else ''
        return f'lost {self.step}: {self.reason}{hint}'

    @property
    def latched(self) -> bool:
        return self.reason.startswith('driver_node is not active')


def describe_state(state) -> str:
    """A supply_state that is not active, in words: its state and why."""
    why = state.stop_reason or state.fault or 'no reason given'
    return f'driver_node is not active ({state.state}): {why}'


class VerdictFollower:
    """What the driver made of a tool's commands (see the module docstring).

    begin(step): the experiment is at `step` (a label such as 'point 3/9 (T 0.06 s, tau
    0.5)'), from now on the driver must stay active; sent(stamp, step): the tool published a
    command stamped `stamp` for `step`; observe(state): each supply_state received, in
    order; returns the Loss it shows, or None. The first loss is kept in `loss`. With
    `any_rejection` a rejection of any command counts (`capsubot drive`: the controller
    commands on its behalf), else only of the tool's own.
    """

    def __init__(self, any_rejection: bool = False) -> None:
        self.any_rejection = any_rejection
        self._steps: dict[tuple[int, int], str] = {}
        self.current_step = ''
        self.following = False
        self.accepted: set[str] = set()
        """The steps of which the driver accepted a command."""
        self.loss: Loss | None = None
        self.latest = None
        """The latest supply_state observed."""

    def begin(self, step: str) -> None:
        self.current_step = step
        self.following = True

    def sent(self, stamp, step: str) -> None:
        self._steps[stamp_key(stamp)] = step
        self.begin(step)

    def observe(self, state) -> Loss | None:
        self.latest = state
        if self.loss is not None:
            return self.loss
        step = self._steps.get(stamp_key(state.last_command_stamp))
        if self.following and state.state != ACTIVE:  # the cause of any rejection that follows
            self.loss = Loss(self.current_step, describe_state(state))
        elif self.following and state.last_rejection and (step is not None or self.any_rejection):
            self.loss = Loss(step or self.current_step,
                             f'driver_node rejected the command: {state.last_rejection}')
        elif step is not None:
            self.accepted.add(step)
        return self.loss

    def ready_problem(self) -> str:
        """Why commanding cannot start now ('' when the latest state is active)."""
        if self.latest is None:
            return 'no supply_state from driver_node yet'
        if self.latest.state != ACTIVE:
            return describe_state(self.latest)
        return ''
