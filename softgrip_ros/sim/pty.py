"""Emulated serial devices on real pseudo-terminals, at stable symlinks in a run directory.

A driver opens ``<run_dir>/<name>`` with pyserial exactly as it opens /dev/serial/by-id/...;
the fake rig holds the master end. Unplugging closes both ends and removes the symlink (the
driver's reads fail as on a USB unplug); replugging makes a new pty and points the symlink at
it, as udev does.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path
import tty

from softgrip_ros.errors import ConfigError

#: Bytes a port holds for a host that is not reading before it drops new bursts (4 s of IMU).
MAX_PENDING = 1 << 17


class RunDirLock:
    """Holds a run directory for one fake rig: a second rig there would steal its ports."""

    def __init__(self, run_dir: Path) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self._handle = open(run_dir / '.lock', 'w')  # noqa: SIM115 - held for the rig's life
        try:
            fcntl.flock(self._handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._handle.close()
            raise ConfigError(f'run directory {run_dir} is in use by another fake rig; give '
                              'this one its own (run_dir)') from None

    def release(self) -> None:
        """Let the directory go."""
        if not self._handle.closed:
            self._handle.close()


class PtyPort:
    """The device end of one emulated serial port."""

    def __init__(self, run_dir: Path, name: str) -> None:
        if not name or '/' in name:
            raise ConfigError(f'port name must be a plain file name, got {name!r}')
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / name
        self._master: int | None = None
        self._slave: int | None = None
        self._target = ''
        self._pending = bytearray()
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
        self._target = os.ttyname(slave)
        self._pending.clear()
        link = self.path.with_name(self.path.name + '.new')
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(self._target, link)
        os.replace(link, self.path)

    def unplug(self) -> None:
        """Close both ends and remove the symlink, as pulling the USB cable does."""
        if self._master is None:
            return
        # The link goes first: a driver reconnecting at this moment must find no port rather
        # than open the one being closed. Only our own link: another rig may have the path.
        if self.path.is_symlink() and os.readlink(self.path) == self._target:
            self.path.unlink()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass  # already closed: the point is that it is gone
        self._master = self._slave = None

    def write(self, data: bytes) -> int:
        """Send bytes to the host; return how many of ``data`` were accepted.

        Callers pass whole frames (a burst of them). A write the pty takes only in part keeps
        its remainder queued ahead of later data, so no frame is ever cut; while that queue is
        over MAX_PENDING (a host that stopped reading), new bursts are dropped whole and
        counted, so no queue grows without bound.
        """
        if self._master is None:
            return 0
        if self._pending and len(self._pending) + len(data) > MAX_PENDING:
            self.dropped_bytes += len(data)
            data = b''
        self._pending += data
        if self._pending:
            try:
                written = os.write(self._master, self._pending)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                if exc.errno not in (errno.EIO, errno.EAGAIN):
                    raise
                written = 0
            del self._pending[:written]
        return len(data)

    def read(self, max_bytes: int = 4096) -> bytes:
        """Return what the host sent, without waiting."""
        if self._master is None:
            return b''
        try:
            return os.read(self._master, max_bytes)
        except (BlockingIOError, InterruptedError):
            return b''
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EBADF):
                return b''  # no host has the port open, or it was unplugged meanwhile
            raise

    def close(self) -> None:
        """Unplug for good."""
        self.unplug()
