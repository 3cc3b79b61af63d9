"""The ports file: where each of the rig's boards is, read and checked.

One short YAML file names each board's serial port (``/dev/softgrip/...`` from the udev rules,
or ``/dev/serial/by-id/...``), how the IMU is reached (I2C bus and address, or the IMU bridge's
serial port) and which calibration files the sensors load. ``config/rig_ports.example.yaml``
is a commented example. Every mistake in it is one :class:`ConfigError` line that names the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.rig import YamlReader, read_yaml_file, shown

#: The boards, by the names the fake rig gives its ports (devices/ports.py, sim/).
LOAD_CELLS = ('load_cell_grasp', 'load_cell_push')
MOTORS = ('motor_grasp', 'motor_push')
IMU = 'imu'
BOARDS = (IMU, *LOAD_CELLS, *MOTORS)
#: The keys each kind of entry takes, and the node parameter each one sets.
LOAD_CELL_KEYS = ('port', 'protocol', 'latency', 'calibration_file')
MOTOR_KEYS = ('port', 'motor_id')
IMU_KEYS = ('transport', 'port', 'protocol', 'latency', 'i2c_bus', 'i2c_address',
            'calibration_file')
PROTOCOLS = ('binary', 'ascii')
#: Where each sensor keeps its calibration when the ports file does not say (the same files
#: as the installed params files name).
DEFAULT_CALIBRATION = {
    'load_cell_grasp': '~/.local/share/softgrip_ros/grasp_load_cell.yaml',
    'load_cell_push': '~/.local/share/softgrip_ros/push_load_cell.yaml',
    IMU: '~/.local/share/softgrip_ros/imu_calibration.yaml',
}
IMU_TRANSPORTS = ('i2c', 'serial')


@dataclass(frozen=True)
class RigPorts:
    """A checked ports file.

    ``boards`` maps each of :data:`BOARDS` to its settings (the keys above, typed), with
    calibration paths expanded; ``rig_file`` is the estimator's rig description ('' for the
    installed one); ``source`` is the file it came from, for messages.
    """

    boards: Mapping[str, Mapping[str, Any]]
    rig_file: str
    source: str

    def serial_ports(self) -> dict[str, str]:
        """Return the serial port of every board reached over serial, by board name."""
        return {name: str(entry['port']) for name, entry in self.boards.items()
                if 'port' in entry and (name != IMU or entry.get('transport') == 'serial')}

    def calibration_files(self) -> dict[str, str]:
        """Return the calibration file each sensor loads ('' for none), by board name."""
        return {name: str(entry.get('calibration_file', ''))
                for name, entry in self.boards.items() if name not in MOTORS}


def _text(r: YamlReader, table: Mapping[str, Any], key: str, path: str) -> str:
    value = table[key]
    if not isinstance(value, str) or not value.strip():
        raise r.fail(r.join(path, key), f'must be a non-empty text, got {shown(value)}')
    return value.strip()


def _board(r: YamlReader, name: str, raw: Any) -> dict[str, Any]:
    keys = IMU_KEYS if name == IMU else LOAD_CELL_KEYS if name in LOAD_CELLS else MOTOR_KEYS
    table = r.mapping(raw, name, set(keys))
    entry: dict[str, Any] = {}
    if name == IMU:
        transport = table.get('transport', 'i2c')
        if transport not in IMU_TRANSPORTS:
            raise r.fail(f'{name}.transport', f'must be one of {", ".join(IMU_TRANSPORTS)}, '
                         f'got {shown(transport)}')
        entry['transport'] = transport
        needs = ('port',) if transport == 'serial' else ()
        refused = ('i2c_bus', 'i2c_address') if transport == 'serial' else ('port',)
        for key in refused:
            if key in table:
                raise r.fail(f'{name}.{key}', f'does not apply to transport {transport}')
        if transport == 'i2c':
            entry['i2c_bus'] = table.get('i2c_bus', 1)
            entry['i2c_address'] = table.get('i2c_address', 0x68)
            if isinstance(entry['i2c_bus'], bool) or not isinstance(entry['i2c_bus'], int) or \
                    not 0 <= entry['i2c_bus'] <= 255:
                raise r.fail(f'{name}.i2c_bus', f'must be a bus number 0..255, got '
                             f'{shown(entry["i2c_bus"])}')
            if entry['i2c_address'] not in (0x68, 0x69):
                raise r.fail(f'{name}.i2c_address', 'must be 0x68 (104, AD0 low) or 0x69 '
                             f'(105, AD0 high), got {shown(entry["i2c_address"])}')
    else:
        needs = ('port',)
    for key in needs:
        r.require(table, key, name)
    if 'port' in table:
        entry['port'] = _text(r, table, 'port', name)
    if 'protocol' in table:
        if table['protocol'] not in PROTOCOLS:
            raise r.fail(f'{name}.protocol', f'must be one of {", ".join(PROTOCOLS)}, got '
                         f'{shown(table["protocol"])}')
        entry['protocol'] = table['protocol']
    if 'latency' in table:
        latency = r.number(table, 'latency', name, positive=False)
        if not 0.0 <= latency <= 0.5:
            raise r.fail(f'{name}.latency', f'must be 0 to 0.5 s, got {latency:g}')
        entry['latency'] = latency
    if 'motor_id' in table:
        entry['motor_id'] = r.integer(table, 'motor_id', name, 0)
        if entry['motor_id'] > 1:
            raise r.fail(f'{name}.motor_id', f'must be 0 or 1, got {entry["motor_id"]}')
    if name in DEFAULT_CALIBRATION:
        value = table.get('calibration_file', DEFAULT_CALIBRATION[name])
        if value in (None, ''):
            entry['calibration_file'] = ''
        else:
            entry['calibration_file'] = str(Path(_text(r, {'calibration_file': value},
                                                       'calibration_file', name)).expanduser())
    return entry


def parse_rig_ports(data: Any, source: str = 'rig_ports.yaml') -> RigPorts:
    """Check a ports file already parsed from YAML."""
    r = YamlReader(source)
    top = r.mapping(data, '', {*BOARDS, 'rig_file'})
    missing = [name for name in BOARDS if name not in top]
    if missing:
        raise r.fail(missing[0], 'missing: the ports file names every board '
                     f'({", ".join(BOARDS)})')
    boards = {name: _board(r, name, top[name]) for name in BOARDS}
    # Each node opens its board's port in a process of its own: two nodes on one port would
    # split its replies between them (and each open may reset the board).
    seen: dict[str, str] = {}
    for name in BOARDS:
        port = boards[name].get('port') if name != IMU or boards[name]['transport'] == 'serial' \
            else None
        if port is None:
            continue
        # Compared where they lead: /dev/softgrip/x and the by-id link to the same tty are one.
        key = os.path.realpath(Path(port).expanduser())
        if key in seen:
            raise r.fail(f'{name}.port', f'{port} is also the port of {seen[key]}: each board '
                         'needs its own port (one node opens each)')
        seen[key] = name
    files: dict[str, str] = {}
    for name, entry in boards.items():
        path = entry.get('calibration_file', '')
        if path and path in files:
            raise r.fail(f'{name}.calibration_file', f'{path} is also the calibration file of '
                         f'{files[path]}: each sensor would overwrite the other')
        files[path] = name
    rig_file = top.get('rig_file')
    if rig_file is None:
        rig_file = ''
    if not isinstance(rig_file, str):
        raise r.fail('rig_file', f'must be a file path or empty, got {shown(rig_file)}')
    return RigPorts(boards, str(Path(rig_file).expanduser()) if rig_file else '', source)


def load_rig_ports(path: str | Path) -> RigPorts:
    """Read and check a ports file; every failure is one ConfigError line."""
    if not str(path).strip():
        raise ConfigError('--rig needs a ports file, got an empty path')
    return parse_rig_ports(read_yaml_file(path, 'ports file'), str(path))
