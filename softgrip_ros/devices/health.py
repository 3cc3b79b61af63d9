"""What a sensor driver says about its health, decided from typed facts rather than strings.

Each driver node gathers :class:`ReaderFacts` (and its sensor's own facts) every check and asks
:func:`load_cell_health` or :func:`imu_health` for the level and message of its /diagnostics
status; the node only builds the message. Also the small bookkeeping both drivers share: a
rate measured over whole windows (:class:`RateWindow`) and the out-of-order guard
(:class:`OrderGuard`). Pure Python: no rclpy here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import enum
import time


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels, by name."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class ReaderFacts:
    """What every driver knows of its reader at one check.

    ``reader_failure``: why the reader thread is gone ('' while it lives, or while stopping);
    ``internal_error``: the last frame-handling failure if one happened since the last check;
    ``link_error``: the last error while the link is down (None while it is up);
    ``sample_age``: s since the last sample (None before the first).
    """

    reader_failure: str
    internal_error: str
    link_error: str | None
    sample_age: float | None
    stale_timeout: float

    @property
    def stale(self) -> bool:
        """Return whether no sample came within the stale timeout."""
        return self.sample_age is None or self.sample_age > self.stale_timeout


def _reader_health(facts: ReaderFacts, what: str) -> tuple[Level, str] | None:
    if facts.reader_failure:
        return Level.ERROR, facts.reader_failure
    if facts.internal_error:
        return Level.ERROR, f'{what} handling failed: {facts.internal_error}'
    if facts.link_error is not None:
        return Level.ERROR, f'disconnected: {facts.link_error}'
    return None


def load_cell_health(facts: ReaderFacts, frozen: bool,
                     saturated_recently: bool) -> tuple[Level, str]:
    """Return a load cell's level and message.

    A frozen or saturated cell publishes no force, so both are errors: a force loop fed by it
    goes stale. Frozen is said only while samples still come (a cell that stopped is stale).
    """
    found = _reader_health(facts, 'frame')
    if found is not None:
        return found
    if frozen and not facts.stale:
        # (The run's length is in the values: a message that changed at every check would
        # be sent at every check.)
        return Level.ERROR, 'readings frozen: identical counts in a row; no force published'
    if saturated_recently:
        return Level.ERROR, 'saturated: the HX711 reads full scale'
    if facts.stale:
        return Level.STALE, 'no recent samples'
    return Level.OK, 'streaming'


def imu_health(facts: ReaderFacts, frozen: bool, calibration_state: str) -> tuple[Level, str]:
    """Return the IMU's level and message.

    Frozen readings and a failed calibration are warnings: the driver still publishes, and
    the estimator judges the samples' freshness itself.
    """
    found = _reader_health(facts, 'sample')
    if found is not None:
        return found
    if facts.stale:
        return Level.STALE, 'no recent samples'
    if frozen:
        return Level.WARN, 'readings frozen: the sensor repeats itself'
    if calibration_state.startswith('failed'):
        return Level.WARN, f'calibration {calibration_state}'
    return Level.OK, 'streaming'


class RateWindow:
    """A count's rate over whole windows of ``window`` s, however often it is asked."""

    def __init__(self, window: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._window = window
        self._clock = clock
        self._start = (clock(), 0)
        self.rate = 0.0

    def update(self, count: int) -> float:
        """Take the running total ``count``; return the rate of the last whole window."""
        now = self._clock()
        start, counted = self._start
        if now - start >= self._window:
            self.rate = (count - counted) / (now - start)
            self._start = (now, count)
        return self.rate


class OrderGuard:
    """Passes only samples stamped after the last one passed, and counts the rest."""

    def __init__(self) -> None:
        self.last_ns: int | None = None
        self.dropped = 0

    def accept(self, stamp_ns: int) -> bool:
        """Return whether a sample stamped ``stamp_ns`` may go out (and note it if so)."""
        if self.last_ns is not None and stamp_ns <= self.last_ns:
            self.dropped += 1
            return False
        self.last_ns = stamp_ns
        return True
