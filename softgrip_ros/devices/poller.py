"""A polled device read in a thread of its own: the I2C twin of devices/reader.StreamReader.

The MPU6050 on a computer's own I2C bus cannot stream; it is asked, a few times per FIFO's
worth of samples. :class:`PollingReader` opens it through its :class:`DeviceLink` (with the
link's backoff and re-initialisation), polls it at a dithered period, and on a failed read
retries a bounded number of times before the chip is re-initialised: a burst of NACKs from
motor noise costs a few samples, a chip that keeps failing is never polled in a tight loop.
Pure Python: no rclpy here.
"""

from __future__ import annotations

from collections.abc import Callable
import random
import threading
import time
from typing import Any

from softgrip_ros.devices.link import DeviceLink
from softgrip_ros.errors import DeviceError
from softgrip_ros.threads import name_os_thread

#: s a failed read waits at most before the next try (2, 4, 8 ... ms before that).
MAX_RETRY_WAIT = 0.05


class PollingReader:
    """Polls ``read()`` every about ``poll_s`` and hands what it returns to ``on_samples``.

    ``retries()`` is how many failed reads in a row are retried before the link is failed (the
    device re-initialised); it is asked at each failure, so a dynamic parameter takes effect
    at once. ``realign()`` runs before the next read after any failure (a failed FIFO
    transfer leaves the FIFO's alignment unknown). ``on_gap()`` says that the samples after
    it do not follow on from those before (nothing is integrated across a failure).
    ``on_warning(exc)`` reports a failed read. ``error`` is what ended the thread, if
    anything did.
    """

    def __init__(self, link: DeviceLink, read: Callable[[], list[Any]],
                 on_samples: Callable[[list[Any]], None], *, poll_s: float,
                 retries: Callable[[], int], realign: Callable[[], None] | None = None,
                 on_gap: Callable[[], None] = lambda: None,
                 on_warning: Callable[[DeviceError], None] = lambda exc: None,
                 name: str = 'poller') -> None:
        self.link = link
        self._read = read
        self._on_samples = on_samples
        self._poll_s = poll_s
        self._retries = retries
        self._realign = realign
        self._on_gap = on_gap
        self._on_warning = on_warning
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._misaligned = False
        self._consecutive_errors = 0
        self.read_errors = 0
        self.reinitialisations = 0
        self.error: BaseException | None = None

    @property
    def running(self) -> bool:
        """Return whether the polling thread is alive."""
        return self._thread.is_alive()

    def start(self) -> None:
        """Start polling."""
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop polling and join the thread (the link stays open: its owner closes it)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        name_os_thread()
        try:
            self._poll()
        except BaseException as exc:  # noqa: BLE001 - kept for the owner's diagnostics
            self.error = exc

    def _poll(self) -> None:
        link = self.link
        next_poll = time.monotonic()
        dither = random.Random(0)
        while not self._stop.is_set():
            if not link.ensure_open():
                self._stop.wait(max(link.seconds_until_attempt(), 0.01))
                continue
            try:
                if self._misaligned and self._realign is not None:
                    self._realign()
                    self._misaligned = False
                samples = self._read()
            except DeviceError as exc:
                self._failed(exc)
                continue
            self._consecutive_errors = 0
            if samples:
                self._on_samples(samples)
            # Dithered: polls locked to the sample period would always see the newest sample
            # at the same age, and the stamp envelope could not find when it was taken.
            next_poll += self._poll_s * (0.5 + dither.random())
            delay = next_poll - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)  # cheaper to wake from than Event.wait at 200 polls a second
            else:
                next_poll = time.monotonic()  # late (a slow bus): do not try to catch up

    def _failed(self, exc: DeviceError) -> None:
        self.read_errors += 1
        self._consecutive_errors += 1
        self._on_warning(exc)
        self._on_gap()
        if self._consecutive_errors > self._retries():
            self._consecutive_errors = 0
            self.reinitialisations += 1
            self.link.fail(exc)
            return
        self._stop.wait(min(0.001 * 2 ** self._consecutive_errors, MAX_RETRY_WAIT))
        self._misaligned = True
