"""Locating the installed config/ files, whichever way the package was installed."""

from __future__ import annotations

import os
from pathlib import Path
import sys

from softgrip_ros.errors import ConfigError

PACKAGE = 'softgrip_ros'


def config_dirs() -> list[Path]:
    """Return the places config/ may be, most specific first.

    An ament prefix (colcon install, or a sourced ROS workspace) wins; then the source tree of an
    editable install; then the share/ folder of a plain pip install into sys.prefix.
    """
    dirs = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix and (Path(prefix) / 'share/ament_index/resource_index/packages' / PACKAGE
                       ).is_file():
            dirs.append(Path(prefix) / 'share' / PACKAGE / 'config')
    dirs.append(Path(__file__).resolve().parent.parent / 'config')
    dirs.append(Path(sys.prefix) / 'share' / PACKAGE / 'config')
    return dirs


#: The longest file name the file systems take (bytes); a longer one is an OSError to stat.
NAME_MAX = 255


def config_file(name: str) -> Path:
    """Return the path of an installed config file such as 'rig.yaml'."""
    if not name or Path(name).name != name or len(name.encode()) > NAME_MAX:
        raise ConfigError(f'config file name must be a plain file name, got {name[:60]!r}')
    for directory in config_dirs():
        candidate = directory / name
        if candidate.is_file():
            return candidate
    searched = ', '.join(str(d) for d in config_dirs())
    raise ConfigError(f'config file {name} not found (looked in {searched})')
