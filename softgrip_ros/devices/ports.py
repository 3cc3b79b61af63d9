"""Where a driver finds its device: a port value as a user writes it, made a path.

A port is a device path (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``), or ``fake_rig:<name>``
for the fake rig's emulated port <name>. The fake rig makes its ports in one run directory
(:func:`default_run_dir`) and the drivers look there, so the two agree on it here, in the
drivers' package: a production node needs nothing from sim/ to open a port.
"""

from __future__ import annotations

import os
from pathlib import Path
import tempfile

from softgrip_ros.errors import ConfigError


def default_run_dir() -> Path:
    """Return $XDG_RUNTIME_DIR/softgrip_ros, else <system temp>/softgrip_ros-<uid>."""
    runtime = os.environ.get('XDG_RUNTIME_DIR')
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / 'softgrip_ros'
    return Path(tempfile.gettempdir()) / f'softgrip_ros-{os.getuid()}'


#: A port value of ``fake_rig:<name>`` means the fake rig's port <name> in its default run dir.
FAKE_RIG_PREFIX = 'fake_rig:'


def resolve_port(value: str) -> str:
    """Return a device path: ``fake_rig:<name>`` resolved, anything else as given."""
    if value.startswith(FAKE_RIG_PREFIX):
        name = value[len(FAKE_RIG_PREFIX):]
        if not name or '/' in name:
            raise ConfigError(f'{value!r}: after {FAKE_RIG_PREFIX} comes a port name such as '
                              'imu or load_cell_grasp')
        return str(default_run_dir() / name)
    return value

