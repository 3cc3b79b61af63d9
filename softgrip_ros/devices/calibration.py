"""Calibrations and their files: the IMU's gyro bias, and each load cell's tare and span.

IMU: gyro bias (and optionally accelerometer offsets) from a still device.

:class:`StillCalibrator` collects a number of samples and accepts them only if the device was
still: every gyro axis's standard deviation under ``max_gyro_stddev`` and the accelerometer's
under ``max_accel_stddev``. The gyro bias is the mean rate. Accelerometer offsets need to know
what the device should have read: with ``accel_mode: known_up`` the IMU is assumed to sit with
its z axis straight up (the cube resting on its base, as on the rig), so it should read
(0, 0, +g) and the offset is the mean less that. A six-face procedure (each axis up and down in
turn) would not need that assumption; it is not implemented, and ``accel_mode: none`` (the
default) leaves the accelerometer alone.

Load cells (:class:`LoadCellCalibration`): the offset (counts at no load, from a tare) and the
scale (counts per newton, from a span with a known reference force); the steady-signal checks
are in ``devices/hx711.py``.

Results are saved to a user-chosen YAML file (written to a temporary file and moved into place,
so a failure never destroys the previous calibration) and loaded with one-line errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import datetime
import math
import os
from pathlib import Path
import tempfile
from typing import Any

import numpy as np
import yaml

from softgrip_ros.errors import ConfigError, reads
from softgrip_ros.model.rig import YamlReader, read_yaml_file

GRAVITY = 9.80665
ACCEL_MODES = ('none', 'known_up')
FILE_KEY = 'softgrip_imu_calibration'
FILE_VERSION = 1


@dataclass(frozen=True)
class ImuCalibration:
    """Offsets subtracted from every sample: gyro (rad/s) and accelerometer (m/s^2)."""

    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_mode: str = 'none'
    samples: int = 0
    gyro_stddev: tuple[float, float, float] = (0.0, 0.0, 0.0)
    created: str = ''
    device: str = ''

    def as_dict(self) -> dict[str, Any]:
        """Return the file's content."""
        return {FILE_KEY: {
            'version': FILE_VERSION,
            'gyro_bias': [float(v) for v in self.gyro_bias],
            'accel_offset': [float(v) for v in self.accel_offset],
            'accel_mode': self.accel_mode,
            'samples': int(self.samples),
            'gyro_stddev': [float(v) for v in self.gyro_stddev],
            'created': self.created,
            'device': self.device,
        }}

    def to_yaml(self) -> str:
        """Return the calibration as the YAML text of its file."""
        return ('# softgrip_ros IMU calibration: subtracted from every sample (rad/s, m/s^2)\n'
                + yaml.safe_dump(self.as_dict(), sort_keys=False))


def save_calibration(calibration: ImuCalibration | LoadCellCalibration,
                     path: str | Path) -> None:
    """Write a calibration file atomically; raise ConfigError (one line) on failure."""
    target = Path(path).expanduser()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=target.parent, prefix=f'.{target.name}.')
        try:
            with os.fdopen(handle, 'w') as out:
                out.write(calibration.to_yaml())
            os.replace(temporary, target)
        except BaseException:
            os.unlink(temporary)
            raise
    except OSError as exc:
        raise ConfigError(f'cannot write calibration file {target}: {exc.strerror}') from None


def _read_yaml(path: str | Path) -> tuple[YamlReader, object]:
    return YamlReader(str(Path(path).expanduser())), read_yaml_file(path, 'calibration file')


@reads('calibration file')
def load_calibration(path: str | Path) -> ImuCalibration:
    """Read an IMU calibration file; any problem is one ConfigError naming the file and key."""
    r, data = _read_yaml(path)
    top = r.mapping(data, '', {FILE_KEY})
    body = r.mapping(r.require(top, FILE_KEY, ''), FILE_KEY,
                     {'version', 'gyro_bias', 'accel_offset', 'accel_mode', 'samples',
                      'gyro_stddev', 'created', 'device'})
    version = r.require(body, 'version', FILE_KEY)
    if version != FILE_VERSION:
        raise r.fail(f'{FILE_KEY}.version', f'must be {FILE_VERSION}, got {version!r}')
    mode = body.get('accel_mode', 'none')
    if mode not in ACCEL_MODES:
        raise r.fail(f'{FILE_KEY}.accel_mode', f'must be one of {ACCEL_MODES}, got {mode!r}')
    gyro = r.vector(body, 'gyro_bias', FILE_KEY)
    accel = (r.vector(body, 'accel_offset', FILE_KEY) if 'accel_offset' in body
             else np.zeros(3))
    if np.abs(gyro).max() > math.radians(250.0):
        raise r.fail(f'{FILE_KEY}.gyro_bias', 'is beyond any MPU6050 range (rad/s expected)')
    if np.abs(accel).max() > 2.0 * GRAVITY:
        raise r.fail(f'{FILE_KEY}.accel_offset', 'is beyond 2 g (m/s^2 expected)')
    stddev = (r.vector(body, 'gyro_stddev', FILE_KEY) if 'gyro_stddev' in body
              else np.zeros(3))
    samples = body.get('samples', 0)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
        raise r.fail(f'{FILE_KEY}.samples', f'must be an integer >= 0, got {samples!r}')
    return ImuCalibration(tuple(gyro.tolist()), tuple(accel.tolist()), mode, samples,
                          tuple(stddev.tolist()), str(body.get('created', '')),
                          str(body.get('device', '')))


@dataclass
class CalibrationResult:
    """What a calibration run ended with: the calibration, or why there is none."""

    calibration: ImuCalibration | None
    message: str


@dataclass
class StillCalibrator:
    """Collects ``samples`` readings and turns them into a calibration if the device was still."""

    samples: int = 1000
    max_gyro_stddev: float = 0.005    # rad/s: about 10x the MPU6050's noise at 42 Hz
    max_accel_stddev: float = 0.2     # m/s^2
    accel_mode: str = 'none'
    device: str = ''
    _gyro: list = field(default_factory=list)
    _accel: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) \
                or not 10 <= self.samples <= 100_000:
            raise ConfigError(f'calibration samples must be 10..100000, got {self.samples!r}')
        if self.accel_mode not in ACCEL_MODES:
            raise ConfigError(f'accel_mode must be one of {ACCEL_MODES}, got '
                              f'{self.accel_mode!r}')
        for name in ('max_gyro_stddev', 'max_accel_stddev'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'{name} must be a finite number > 0, got {value!r}')

    @property
    def done(self) -> bool:
        """Return whether enough samples have been collected."""
        return len(self._gyro) >= self.samples

    def add(self, gyro: tuple[float, float, float], accel: tuple[float, float, float]) -> bool:
        """Take one raw (uncalibrated) sample; return whether collection is complete."""
        if not self.done:
            self._gyro.append(gyro)
            self._accel.append(accel)
        return self.done

    def result(self) -> CalibrationResult:
        """Return the calibration, or the reason the device was not still enough."""
        if not self.done:
            return CalibrationResult(None, f'only {len(self._gyro)} of {self.samples} samples')
        gyro, accel = np.array(self._gyro), np.array(self._accel)
        gyro_std, accel_std = gyro.std(axis=0), accel.std(axis=0)
        if gyro_std.max() > self.max_gyro_stddev:
            return CalibrationResult(None, f'not still: gyro stddev {gyro_std.max():.4f} rad/s '
                                     f'over {self.max_gyro_stddev:g}; keep the rig still')
        if accel_std.max() > self.max_accel_stddev:
            return CalibrationResult(None, f'not still: accelerometer stddev '
                                     f'{accel_std.max():.3f} m/s^2 over '
                                     f'{self.max_accel_stddev:g}; keep the rig still')
        accel_offset = np.zeros(3)
        mean_accel = accel.mean(axis=0)
        if self.accel_mode == 'known_up':
            if mean_accel[2] < 0.9 * GRAVITY or np.hypot(*mean_accel[:2]) > 0.2 * GRAVITY:
                return CalibrationResult(None, 'accel_mode known_up needs the IMU z axis up; '
                                         f'it reads {np.round(mean_accel, 2).tolist()} m/s^2')
            accel_offset = mean_accel - (0.0, 0.0, GRAVITY)
        bias = gyro.mean(axis=0)
        calibration = ImuCalibration(
            tuple(bias.tolist()), tuple(accel_offset.tolist()), self.accel_mode, len(gyro),
            tuple(gyro_std.tolist()), now_iso(), self.device)
        return CalibrationResult(calibration, f'gyro bias {np.round(bias, 5).tolist()} rad/s '
                                 f'from {len(gyro)} samples')


LOAD_CELL_KEY = 'softgrip_load_cell_calibration'


@dataclass(frozen=True)
class LoadCellCalibration:
    """One cell's offset (counts at no load) and scale (counts per newton, non-zero)."""

    offset: float
    scale: float
    tared: str = ''
    spanned: str = ''
    reference_force: float = 0.0
    device: str = ''

    def __post_init__(self) -> None:
        if not (math.isfinite(self.offset) and math.isfinite(self.scale) and self.scale != 0.0):
            raise ConfigError(f'a load-cell calibration needs a finite offset and a finite, '
                              f'non-zero scale; got {self.offset!r}, {self.scale!r}')

    def to_yaml(self) -> str:
        """Return the calibration as the YAML text of its file."""
        body = {LOAD_CELL_KEY: {
            'version': FILE_VERSION, 'offset': float(self.offset), 'scale': float(self.scale),
            'tared': self.tared, 'spanned': self.spanned,
            'reference_force': float(self.reference_force), 'device': self.device}}
        return ('# softgrip_ros load-cell calibration: force = sign * (counts - offset) / scale\n'
                + yaml.safe_dump(body, sort_keys=False))


def now_iso() -> str:
    """Return the current UTC time as the calibration files write it."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


@reads('calibration file')
def load_load_cell_calibration(path: str | Path) -> LoadCellCalibration:
    """Read a load-cell calibration file; any problem is one ConfigError naming the key."""
    r, data = _read_yaml(path)
    top = r.mapping(data, '', {LOAD_CELL_KEY})
    body = r.mapping(r.require(top, LOAD_CELL_KEY, ''), LOAD_CELL_KEY,
                     {'version', 'offset', 'scale', 'tared', 'spanned', 'reference_force',
                      'device'})
    version = r.require(body, 'version', LOAD_CELL_KEY)
    if version != FILE_VERSION:
        raise r.fail(f'{LOAD_CELL_KEY}.version', f'must be {FILE_VERSION}, got {version!r}')
    offset = r.number(body, 'offset', LOAD_CELL_KEY, positive=False)
    scale = r.number(body, 'scale', LOAD_CELL_KEY, positive=False)
    if scale == 0.0:
        raise r.fail(f'{LOAD_CELL_KEY}.scale', 'must not be zero (counts per newton)')
    reference = r.number(body, 'reference_force', LOAD_CELL_KEY, positive=False, default=0.0)
    return LoadCellCalibration(offset, scale, str(body.get('tared', '')),
                               str(body.get('spanned', '')), reference,
                               str(body.get('device', '')))
