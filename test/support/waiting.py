"""Polling with a deadline, for tests that wait on threads, ptys and the ROS graph.

The deadline is generous and only bounds a hang; no test asserts how fast anything was.
"""

from __future__ import annotations

from collections.abc import Callable
import time


def wait_for(predicate: Callable[[], object], timeout: float = 15.0) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` seconds pass; return its last truth."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
