"""Emulated serial devices on real pseudo-terminals, at stable symlinks in a run directory.

A driver opens ``<run_dir>/<name>`` with pyserial exactly as it opens /dev/serial/by-id/...;
the fake rig holds the master end. Unplugging closes both ends and removes the symlink (the
driver's reads fail as on a USB unplug); replugging makes a new pty and points the symlink at
it, as udev does.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
import tempfile
import tty

from softgrip_ros.errors import ConfigError


def default_run_dir() -> Path:
    """Return $XDG_RUNTIME_DIR/softgrip_ros, else <system temp>/softgrip_ros-<uid>."""
    runtime = os.environ.get('XDG_RUNTIME_DIR')
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / 'softgrip_ros'
    return Path(tempfile.gettempdir()) / f'softgrip_ros-{os.getuid()}'


class PtyPort:
    """The device end of one emulated serial port."""

    def __init__(self, run_dir: Path, name: str) -> None:
        if not name or '/' in name:
            raise ConfigError(f'port name must be a plain file name, got {name!r}')
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / name
        self._master: int | None = None
        self._slave: int | None = None
        self.dropped_bytes = 0
        self.plug()

    @property
    def plugged(self) -> bool:
        """Return whether the device is plugged in."""
        return self._master is not None

    def plug(self) -> None:
        """Create a new pty and point the symlink at it (a replug if it was unplugged)."""
        if self._master is not None:
            return
        master, slave = os.openpty()
        # Raw from the start: no echo of the device's bytes, no newline translation of binary.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = self.path.with_name(self.path.name + '.new')
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(os.ttyname(slave), link)
        os.replace(link, self.path)

    def unplug(self) -> None:
        """Close both ends and remove the symlink, as pulling the USB cable does."""
        if self._master is None:
            return
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass  # already closed: the point is that it is gone
        self._master = self._slave = None
        if self.path.is_symlink():
            self.path.unlink()

    def write(self, data: bytes) -> int:
        """Send bytes to the host; bytes that do not fit (no reader) are dropped and counted."""
        if self._master is None or not data:
            return 0
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            written = 0
        self.dropped_bytes += len(data) - written
        return written

    def read(self, max_bytes: int = 4096) -> bytes:
        """Return what the host sent, without waiting."""
        if self._master is None:
            return b''
        try:
            return os.read(self._master, max_bytes)
        except (BlockingIOError, InterruptedError):
            return b''
        except OSError as exc:
            if exc.errno == errno.EIO:
                return b''  # no host has the port open
            raise

    def close(self) -> None:
        """Unplug for good."""
        self.unplug()
