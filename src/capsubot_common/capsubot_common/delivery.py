"""Waiting for reliable subscribers to acknowledge what was published, without stopping
the process's other threads (no rclpy import at module level).

rclpy's `Publisher.wait_for_all_acked(timeout)` keeps the GIL for as long as it waits
(measured: a Python thread beside it ran once in a 2 s wait). In driver_node that thread
is the SCPI worker, which feeds the supply's I/O watchdog and sends OUTP OFF: a 1.5 s
wait for a subscriber that died let the instrument's watchdog trip. So the question is
asked without waiting, and the caller sleeps (GIL released) between asks.
"""
from __future__ import annotations

import time

ACK_POLL_S = 0.01  # s between asks


def wait_for_acknowledgement(publisher, timeout_s: float, poll_s: float = ACK_POLL_S) -> bool:
    """True once every matched reliable subscriber has acknowledged every sample `publisher`
    sent (at once when none is matched); False if that did not happen within `timeout_s`."""
    from rclpy.duration import Duration
    no_wait = Duration(seconds=0)
    deadline = time.monotonic() + timeout_s
    while not publisher.wait_for_all_acked(no_wait):
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)
    return True
