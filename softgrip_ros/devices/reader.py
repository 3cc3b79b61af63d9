"""A reader thread: device link bytes into a parser, frames out to a callback with arrival time.

Drivers read hardware in a dedicated thread (rclpy timers cost too much above about 100 Hz in
Python); this is that thread, shared by every serial driver. The parser is reset whenever the
link drops, so half a frame from before an unplug never joins bytes from after it.
"""

from __future__ import annotations

from collections.abc import Callable
import threading
import time

from softgrip_ros.devices.link import DeviceLink, LinkState
from softgrip_ros.devices.protocol import Frame, StreamParser
from softgrip_ros.threads import name_os_thread

#: Bytes asked for per read: several frames, and bounded so one read never holds much.
READ_CHUNK = 512


class StreamReader:
    """Runs ``link.read`` -> ``parser.feed`` -> ``on_frames(frames, arrival_ns)`` in a thread.

    ``clock_ns`` gives the arrival time of each chunk: the monotonic clock, which stamps are
    mapped in (devices/clock.py). ``on_disconnect`` is called in this thread with the parser's
    reset when the link drops, for whatever else must start again (a decoder's clock).
    ``pause`` (s): wait this long after each read that brought bytes, so that a stream whose
    timing does not matter (acknowledgements that are only counted) is read in batches.
    Exceptions from ``on_frames`` are the caller's bugs: they stop the thread and are kept in
    :attr:`error` for the node to report, rather than dying silently.
    """

    def __init__(self, link: DeviceLink, parser: StreamParser,
                 on_frames: Callable[[list[Frame], int], None],
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 name: str = 'softgrip-reader', pause: float = 0.0,
                 on_disconnect: Callable[[], None] | None = None) -> None:
        self.link = link
        self._pause = pause
        self.parser = parser
        self._on_frames = on_frames
        self._clock_ns = clock_ns
        self._on_disconnect = on_disconnect
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._state = link.state
        self.error: BaseException | None = None

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        """Ask the thread to end and wait for it; return whether it ended in time."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        """Return whether the thread is alive."""
        return self._thread.is_alive()

    def _run(self) -> None:
        name_os_thread()
        try:
            while not self._stop.is_set():
                data = self.link.read(READ_CHUNK, self._stop)
                arrival_ns = self._clock_ns()
                if self.link.state is not self._state:
                    self._state = self.link.state
                    if self._state is LinkState.DISCONNECTED:
                        self.parser.reset()
                        if self._on_disconnect is not None:
                            self._on_disconnect()
                if data:
                    frames = self.parser.feed(data)
                    if frames:
                        self._on_frames(frames, arrival_ns)
                    if self._pause:
                        self._stop.wait(self._pause)
        except BaseException as exc:  # noqa: B036 - kept for the owner to report
            self.error = exc
