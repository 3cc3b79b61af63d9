"""IMU calibration: a still device's bias, the still check, and its file."""

from __future__ import annotations

import numpy as np
import pytest

from softgrip_ros.devices.calibration import (
    ImuCalibration,
    StillCalibrator,
    load_calibration,
    save_calibration,
)
from softgrip_ros.errors import ConfigError

G = 9.80665


def feed(calibrator, gyro_mean, accel_mean, gyro_noise=5e-4, accel_noise=0.02, seed=0):
    rng = np.random.default_rng(seed)
    while not calibrator.add(tuple(rng.normal(gyro_mean, gyro_noise)),
                             tuple(rng.normal(accel_mean, accel_noise))):
        pass


def test_the_bias_of_a_still_device_is_its_mean_rate():
    calibrator = StillCalibrator(samples=2000)
    feed(calibrator, (0.01, -0.02, 0.005), (0.1, 0.0, G))
    result = calibrator.result()
    assert result.calibration.gyro_bias == pytest.approx((0.01, -0.02, 0.005), abs=5e-5)
    assert result.calibration.accel_offset == (0.0, 0.0, 0.0)  # accel_mode none
    assert result.calibration.samples == 2000


def test_a_moving_device_is_not_calibrated():
    calibrator = StillCalibrator(samples=500)
    feed(calibrator, (0.0, 0.0, 0.0), (0.0, 0.0, G), gyro_noise=0.05)
    result = calibrator.result()
    assert result.calibration is None and 'not still' in result.message


def test_known_up_takes_the_accelerometer_offset_against_one_g_on_z():
    calibrator = StillCalibrator(samples=2000, accel_mode='known_up')
    feed(calibrator, (0.0, 0.0, 0.0), (0.2, -0.1, G + 0.3))
    offset = calibrator.result().calibration.accel_offset
    assert offset == pytest.approx((0.2, -0.1, 0.3), abs=5e-3)
    upside_down = StillCalibrator(samples=100, accel_mode='known_up')
    feed(upside_down, (0.0, 0.0, 0.0), (0.0, 0.0, -G))
    assert 'z axis up' in upside_down.result().message


def test_a_saved_calibration_loads_back_the_same(tmp_path):
    calibration = ImuCalibration((0.01, -0.02, 0.003), (0.1, 0.0, -0.2), 'known_up', 1000,
                                 (1e-4, 2e-4, 3e-4), '2026-12-13T00:00:00+00:00', 'i2c-1@0x68')
    path = tmp_path / 'sub' / 'imu_calibration.yaml'
    save_calibration(calibration, path)
    assert load_calibration(path) == calibration


def test_a_failed_save_keeps_the_previous_file(tmp_path):
    path = tmp_path / 'cal.yaml'
    save_calibration(ImuCalibration(gyro_bias=(0.5, 0.0, 0.0)), path)
    blocker = tmp_path / 'cal.yaml.d'
    blocker.mkdir()
    with pytest.raises(ConfigError, match='cannot write calibration file'):
        save_calibration(ImuCalibration(), tmp_path / 'cal.yaml' / 'x.yaml')
    assert load_calibration(path).gyro_bias == (0.5, 0.0, 0.0)


@pytest.mark.parametrize('text, message', [
    ('a: [1, 2', 'at line 1'),
    ('other: 1\n', 'unknown key'),
    ('softgrip_imu_calibration: {version: 2, gyro_bias: [0, 0, 0]}\n', 'version: must be 1'),
    ('softgrip_imu_calibration: {version: 1, gyro_bias: [0, 0]}\n', 'gyro_bias: must be a list'),
    ('softgrip_imu_calibration: {version: 1, gyro_bias: [9, 0, 0]}\n', 'beyond any MPU6050'),
    ('softgrip_imu_calibration: {version: 1, gyro_bias: [0, 0, 0], accel_mode: up}\n',
     'accel_mode: must be one of'),
])
def test_a_bad_file_is_one_line_naming_what_is_wrong(tmp_path, text, message):
    path = tmp_path / 'cal.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as caught:
        load_calibration(path)
    assert '\n' not in str(caught.value) and str(path) in str(caught.value)


def test_a_missing_or_binary_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match='cannot read calibration file'):
        load_calibration(tmp_path / 'absent.yaml')
    binary = tmp_path / 'cal.yaml'
    binary.write_bytes(b'\xff\xfe\x00\x81')
    with pytest.raises(ConfigError, match='not a UTF-8 text file'):
        load_calibration(binary)


@pytest.mark.parametrize('kwargs', [{'samples': 5}, {'accel_mode': 'six_face'},
                                    {'max_gyro_stddev': 0.0}])
def test_bad_calibrator_settings_are_refused(kwargs):
    with pytest.raises(ConfigError):
        StillCalibrator(**kwargs)
