"""Samples handed from a device's reader thread to the one request waiting for them.

A calibration, a tare or a span is a service that waits for a number of samples while the
reader thread goes on publishing; :class:`SampleHandover` passes each sample to the request
under way, and only to it. Pure Python: no rclpy here.
"""

from __future__ import annotations

from collections.abc import Callable
import threading
import time
from typing import Any

#: A service refuses a collection (a calibration, a tare) that would wait longer than this.
MAX_COLLECTION_WAIT = 120.0  # s


class Collection:
    """One request's samples, gathered by a reader thread; ``done`` is set when complete.

    ``collector`` has ``add(*sample) -> bool`` (True once it has enough), as the calibrators
    in devices/calibration.py and devices/hx711.py do. ``superseded``: a newer request took
    over before this one completed.
    """

    def __init__(self, collector: Any) -> None:
        self.collector = collector
        self.done = threading.Event()
        self.superseded = False

    def wait(self, timeout: float, alive: Callable[[], bool]) -> bool:
        """Wait up to ``timeout`` s for completion, giving up as soon as ``alive()`` is false.

        In slices, so that a shutdown (SIGINT while a service waits here) is not held up.
        """
        deadline = time.monotonic() + timeout
        while alive():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            if self.done.wait(min(left, 0.1)):
                return True
        return False


class SampleHandover:
    """Hands samples from a node's reader thread to the one request waiting for them.

    A service begins a collection and waits on it; the reader offers every sample. Only the
    current collection gets samples: a request that timed out (cancelled) or was superseded
    by a newer one is left alone, so one request's samples never complete another's.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: Collection | None = None

    @property
    def active(self) -> bool:
        """Return whether a collection is under way."""
        return self._current is not None

    def begin(self, collector: Any) -> Collection:
        """Start collecting into ``collector``; a collection under way is superseded."""
        collection = Collection(collector)
        with self._lock:
            previous, self._current = self._current, collection
        if previous is not None:
            previous.superseded = True
            previous.done.set()  # its waiter finds it superseded and says so
        return collection

    def offer(self, *sample: Any) -> None:
        """Give one sample to the current collection (called by the reader thread)."""
        collection = self._current
        if collection is None or not collection.collector.add(*sample):
            return
        with self._lock:
            if self._current is collection:
                self._current = None
        collection.done.set()

    def cancel(self, collection: Collection) -> None:
        """Stop collecting for ``collection`` (its waiter gave up)."""
        with self._lock:
            if self._current is collection:
                self._current = None
