"""When the SCPI backend loads, triggers and re-arms a list, and when a start counts as late
(integer nanoseconds, no I/O).

A change is loaded during the running list's last off-time and triggered on the period
boundary; from a stopped output it is loaded at once and triggered at its planned start.
Every command to the instrument travels the same way (one network transit from the driver
to the supply), so the list's phase relative to the driver's own commands is set by when
the trigger is *sent*: the lateness of a start is the time the trigger went out after the
planned start, not the round trip of the error check that confirms it (on a LAN-attached
N6700 that alone takes 1-3 ms).
"""
from __future__ import annotations

from ..schedule import PwmSchedule

# No read-back is started closer than this to a timed list change or trigger
# (a real N6700 MEAS takes ~20 ms with its default sense settings).
READBACK_GUARD_NS = 50_000_000
# A trigger sent later than planned by more than this is remembered as the list's
# phase offset, which the next change follows (so it never cuts a pulse).
LATENESS_TOLERANCE_NS = 200_000
MAX_LIST_COUNT = 4096  # LIST:COUN of the N6700


def shared_list_count(pwm: PwmSchedule, deadman_s: float) -> int:
    """LIST:COUN of a list on an instrument shared by several drivers: the list runs out
    (output back to 0 V) within `deadman_s` of its trigger, and has at least two periods so
    that the re-arm on a boundary always has a period to spare."""
    return max(2, min(MAX_LIST_COUNT, int(round(deadman_s * 1e9)) // pwm.period_ns))


def rearm_boundary_ns(start_ns: int, pwm: PwmSchedule, count: int) -> int:
    """The period boundary at which a finite list triggered at `start_ns` is triggered again
    (half-way: the other half is the slack for a driver that is late)."""
    return start_ns + max(1, count // 2) * pwm.period_ns


def change_times(start_ns: int, running: PwmSchedule | None, phase_offset_ns: int,
                 now_ns: int) -> tuple[int, int]:
    """(load at, trigger at) for a schedule planned from `start_ns` on.

    The instrument's list runs `phase_offset_ns` behind the published schedule when its last
    trigger was late; the abort follows the instrument's actual phase (one step, at most
    half the off-time, into the last off-time, never cutting a pulse) and the trigger goes
    out at the planned start whenever the load is done by then.
    """
    if running is None:
        return now_ns, start_ns
    off_ns = running.period_ns - running.on_ns
    prepare_at = start_ns + phase_offset_ns - off_ns + min(running.step_ns, off_ns // 2)
    return prepare_at, max(start_ns, prepare_at)


def late_start(start_ns: int, received_ns: int, loaded_ns: int, sent_ns: int, step_ns: int,
               change: bool) -> str:
    """Why a list triggered at `sent_ns` started late, '' when it did not: later than one
    step of its grid (its resolution) after `start_ns`. `received_ns`: when the backend got
    the schedule, `loaded_ns`: when its load was done; `change`: a list was running."""
    late_ns = sent_ns - start_ns
    if late_ns <= max(step_ns, LATENESS_TOLERANCE_NS):
        return ''
    if received_ns > start_ns:
        return (f'the schedule reached the supply\'s worker {(received_ns - start_ns) / 1e6:.1f} '
                'ms after its planned start: schedule_lead_time is shorter than the way from '
                'the command to the driver')
    if loaded_ns > start_ns:
        where = ("the running list's last off-time before the boundary" if change
                 else 'schedule_lead_time')
        return (f'loading the list ended {(loaded_ns - start_ns) / 1e6:.1f} ms after the '
                f'planned start: the supply takes longer to load a list than {where}')
    return (f'the trigger went out {late_ns / 1e6:.1f} ms late although the list was loaded '
            'in time: the driver did not run on time (machine load)')
