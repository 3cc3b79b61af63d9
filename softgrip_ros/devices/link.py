"""A device link that survives unplugging: close cleanly, report DISCONNECTED, reopen with backoff.

:class:`DeviceLink` wraps a transport factory (open a serial port by path, say) and the device's
initialisation. Any :class:`~softgrip_ros.errors.DeviceError` closes the transport and schedules
a reopen after a capped exponential backoff; reopening re-runs the initialisation. While
disconnected, :meth:`DeviceLink.read` sleeps until the next attempt is due (on a stop event, so a
shutdown is never delayed), so a reader thread never busy-loops, and nothing queues up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import enum
import threading
import time
from typing import Generic, TypeVar

from softgrip_ros.errors import ConfigError, DeviceError

T = TypeVar('T')


class LinkState(enum.Enum):
    """Whether a link has an open, initialised transport."""

    CONNECTED = 'connected'
    DISCONNECTED = 'disconnected'


@dataclass
class Backoff:
    """Capped exponential backoff: initial, initial * factor, ... up to cap (seconds)."""

    initial: float = 0.1
    factor: float = 2.0
    cap: float = 5.0

    def __post_init__(self) -> None:
        if not (0.0 < self.initial <= self.cap and self.factor >= 1.0):
            raise ConfigError('backoff needs 0 < initial <= cap and factor >= 1, got '
                              f'{self.initial}, {self.cap}, {self.factor}')
        self._next = self.initial

    def next_delay(self) -> float:
        """Return the delay before the next attempt, and lengthen the one after it."""
        delay = self._next
        self._next = min(self._next * self.factor, self.cap)
        return delay

    def reset(self) -> None:
        """Start again from the initial delay (after a success)."""
        self._next = self.initial


@dataclass
class LinkStats:
    """Running counts for diagnostics."""

    opens: int = 0
    failed_opens: int = 0
    disconnects: int = 0
    last_error: str = ''
    last_errno: int | None = None


class DeviceLink(Generic[T]):
    """A reconnecting link over any transport with ``read``, ``write`` and ``close``.

    ``open_transport`` opens and returns a transport or raises DeviceError; ``initialise``
    configures the device on a freshly opened transport (it may raise DeviceError too).
    ``on_state`` is called with the new state on every change, from the calling thread.
    """

    def __init__(self, open_transport: Callable[[], T],
                 initialise: Callable[[T], None] | None = None,
                 backoff: Backoff | None = None,
                 on_state: Callable[[LinkState], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._open_transport = open_transport
        self._initialise = initialise
        self._backoff = backoff or Backoff()
        self._on_state = on_state
        self._clock = clock
        self._lock = threading.RLock()
        self._transport: T | None = None
        self._next_attempt = clock()
        self.state = LinkState.DISCONNECTED
        self.stats = LinkStats()

    @property
    def transport(self) -> T | None:
        """Return the open transport, or None while disconnected."""
        return self._transport

    def seconds_until_attempt(self) -> float:
        """Return how long until the next reopen is due (0 when connected or due)."""
        if self.state is LinkState.CONNECTED:
            return 0.0
        return max(0.0, self._next_attempt - self._clock())

    def ensure_open(self) -> bool:
        """Try to open if disconnected and an attempt is due; return whether connected."""
        with self._lock:
            if self.state is LinkState.CONNECTED:
                return True
            if self._clock() < self._next_attempt:
                return False
            try:
                transport = self._open_transport()
            except DeviceError as exc:
                self._failed(exc, counted_as_open=True)
                return False
            try:
                if self._initialise is not None:
                    self._initialise(transport)
            except DeviceError as exc:
                _close_quietly(transport)
                self._failed(exc, counted_as_open=True)
                return False
            self._transport = transport
            self._backoff.reset()
            self.stats.opens += 1
            self._set_state(LinkState.CONNECTED)
            return True

    def fail(self, error: DeviceError) -> None:
        """Report that the transport broke: close it and schedule a reopen."""
        with self._lock:
            if self._transport is not None:
                _close_quietly(self._transport)
                self._transport = None
                self.stats.disconnects += 1
            self._failed(error, counted_as_open=False)

    def read(self, max_bytes: int, stop: threading.Event | None = None) -> bytes:
        """Return bytes from the device, or b'' while disconnected (after waiting for a retry).

        Blocks at most the transport's timeout when connected, and at most until the next
        reopen attempt (or ``stop``) when not.
        """
        if not self.ensure_open():
            wait = self.seconds_until_attempt()
            if wait > 0.0:
                if stop is None:
                    time.sleep(wait)
                else:
                    stop.wait(wait)
            return b''
        transport = self._transport
        if transport is None:  # another thread failed it since ensure_open
            return b''
        try:
            return transport.read(max_bytes)  # type: ignore[attr-defined]
        except DeviceError as exc:
            self.fail(exc)
            return b''

    def write(self, data: bytes) -> bool:
        """Send bytes if connected; return False (and schedule a reopen) when that fails."""
        # Not under the lock: a write may take up to its timeout, and a reader or a shutdown's
        # zero command must not wait behind it.
        transport = self._transport
        if transport is None:
            return False
        try:
            transport.write(data)  # type: ignore[attr-defined]
            return True
        except DeviceError as exc:
            self.fail(exc)
            return False

    def close(self) -> None:
        """Close the transport for good (no reopen until ensure_open is called again)."""
        with self._lock:
            if self._transport is not None:
                _close_quietly(self._transport)
                self._transport = None
            self._set_state(LinkState.DISCONNECTED)

    def _failed(self, error: DeviceError, counted_as_open: bool) -> None:
        if counted_as_open:
            self.stats.failed_opens += 1
        self.stats.last_error = str(error)
        self.stats.last_errno = error.errno
        self._next_attempt = self._clock() + self._backoff.next_delay()
        self._set_state(LinkState.DISCONNECTED)

    def _set_state(self, state: LinkState) -> None:
        changed = state is not self.state
        self.state = state
        if changed and self._on_state is not None:
            self._on_state(state)


def _close_quietly(transport: object) -> None:
    try:
        transport.close()  # type: ignore[attr-defined]
    except DeviceError:
        pass  # a transport that fails to close is gone either way
