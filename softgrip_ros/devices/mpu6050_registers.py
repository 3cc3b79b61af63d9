"""The MPU6050's register map and conversions, shared by the driver and the fake rig's emulator.

Numbers from the InvenSense MPU-6000/MPU-6050 Register Map and Descriptions (RM-MPU-6000A,
rev. 4.2) and Product Specification (PS-MPU-6000A, rev. 3.4).
"""

from __future__ import annotations

from typing import NamedTuple

from softgrip_ros.errors import ConfigError

ADDRESS = 0x68          # AD0 low; 0x69 with AD0 high
WHO_AM_I_VALUE = 0x68

SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
FIFO_EN = 0x23
INT_ENABLE = 0x38
INT_STATUS = 0x3A
ACCEL_XOUT_H = 0x3B     # 14 data bytes from here: accel x, y, z, temperature, gyro x, y, z
TEMP_OUT_H = 0x41
GYRO_XOUT_H = 0x43
USER_CTRL = 0x6A
PWR_MGMT_1 = 0x6B
PWR_MGMT_2 = 0x6C
FIFO_COUNT_H = 0x72
FIFO_R_W = 0x74
WHO_AM_I = 0x75

DATA_LENGTH = 14
FIFO_SIZE = 1024

# Bits
PWR_DEVICE_RESET = 0x80
PWR_SLEEP = 0x40
USER_FIFO_EN = 0x40
USER_FIFO_RESET = 0x04
FIFO_TEMP = 0x80
FIFO_GYRO = 0x70        # XG, YG, ZG
FIFO_ACCEL = 0x08
INT_FIFO_OFLOW = 0x10
INT_DATA_RDY = 0x01

STANDARD_GRAVITY = 9.80665  # m/s^2 per g

#: Full-scale settings: FS_SEL / AFS_SEL value -> (range, counts per unit).
GYRO_RANGES_DPS = {0: (250, 131.0), 1: (500, 65.5), 2: (1000, 32.8), 3: (2000, 16.4)}
ACCEL_RANGES_G = {0: (2, 16384.0), 1: (4, 8192.0), 2: (8, 4096.0), 3: (16, 2048.0)}


class DlpfSetting(NamedTuple):
    """One DLPF_CFG row: bandwidths (Hz) and delays (s) of accelerometer and gyroscope."""

    accel_bandwidth: float
    accel_delay: float
    gyro_bandwidth: float
    gyro_delay: float
    gyro_output_rate: float


#: CONFIG.DLPF_CFG -> the register map's table (setting 7 is reserved; it behaves like 0).
DLPF = {
    0: DlpfSetting(260.0, 0.0, 256.0, 0.00098, 8000.0),
    1: DlpfSetting(184.0, 0.0020, 188.0, 0.0019, 1000.0),
    2: DlpfSetting(94.0, 0.0030, 98.0, 0.0028, 1000.0),
    3: DlpfSetting(44.0, 0.0049, 42.0, 0.0048, 1000.0),
    4: DlpfSetting(21.0, 0.0085, 20.0, 0.0083, 1000.0),
    5: DlpfSetting(10.0, 0.0138, 10.0, 0.0134, 1000.0),
    6: DlpfSetting(5.0, 0.0190, 5.0, 0.0186, 1000.0),
}

#: Product specification: noise spectral densities.
GYRO_NOISE_DPS_PER_SQRT_HZ = 0.005
ACCEL_NOISE_G_PER_SQRT_HZ = 400e-6


def sample_rate(smplrt_div: int, dlpf_cfg: int) -> float:
    """Return the sample rate (Hz): gyro output rate / (1 + SMPLRT_DIV)."""
    return dlpf(dlpf_cfg).gyro_output_rate / (1 + (smplrt_div & 0xFF))


def dlpf(dlpf_cfg: int) -> DlpfSetting:
    """Return the DLPF row of a CONFIG value's low three bits."""
    return DLPF.get(dlpf_cfg & 0x07, DLPF[0])


def temperature_celsius(counts: int) -> float:
    """Return the die temperature of a TEMP_OUT reading."""
    return counts / 340.0 + 36.53


def temperature_counts(celsius: float) -> int:
    """Return the TEMP_OUT reading of a die temperature."""
    return round((celsius - 36.53) * 340.0)


def gyro_scale(fs_sel: int) -> float:
    """Return gyro counts per degree per second for FS_SEL 0..3."""
    if fs_sel not in GYRO_RANGES_DPS:
        raise ConfigError(f'gyro FS_SEL must be 0..3, got {fs_sel!r}')
    return GYRO_RANGES_DPS[fs_sel][1]


def accel_scale(afs_sel: int) -> float:
    """Return accelerometer counts per g for AFS_SEL 0..3."""
    if afs_sel not in ACCEL_RANGES_G:
        raise ConfigError(f'accelerometer AFS_SEL must be 0..3, got {afs_sel!r}')
    return ACCEL_RANGES_G[afs_sel][1]
