"""A register-level MPU6050 emulator: the fake rig's IMU, on an in-process I2C bus.

It implements the I2C transport's interface (read_byte, write_byte, read_block, close), so the
driver talks to it exactly as to /dev/i2c-N through smbus2. The simulation feeds it the cube's
true specific force and angular rate (body frame, SI) at the physics rate; it produces samples at
the configured sample rate through the configured low-pass filter and full-scale range, with
noise from the product specification's spectral densities, a fixed per-seed bias, saturation
and temperature, into the data registers and, when enabled, the 1024-byte FIFO.

Simplifications, stated: the DLPF is a first-order low-pass at the datasheet bandwidth (the
chip's filter is of higher order; delays come out within about 1 ms); samples are produced at
most once per feed, so a sample rate above the physics rate is capped by it.
"""

from __future__ import annotations

from collections import deque
import errno
import math
import struct

import numpy as np

from softgrip_ros.devices import mpu6050 as reg
from softgrip_ros.errors import DeviceError

_DATA = struct.Struct('>7h')


class Mpu6050Emulator:
    """The chip's registers and signal chain; see the module docstring."""

    def __init__(self, seed: int = 0, gyro_bias_dps: float = 1.0, accel_bias_g: float = 0.02,
                 temperature: float = 25.0) -> None:
        self._rng = np.random.default_rng(seed)
        # A part's zero-rate and zero-g offsets: fixed for its life, different per part.
        self.gyro_bias = self._rng.normal(0.0, gyro_bias_dps, 3)
        self.accel_bias = self._rng.normal(0.0, accel_bias_g, 3)
        self.temperature = temperature
        self.stuck = False
        self._error_burst: list[int] = []
        self.transactions = 0
        self._reset()

    def _reset(self) -> None:
        self._regs = bytearray(128)
        self._regs[reg.PWR_MGMT_1] = reg.PWR_SLEEP  # the chip wakes up asleep
        self._regs[reg.WHO_AM_I] = reg.WHO_AM_I_VALUE
        self._fifo: deque[int] = deque()
        self._filtered_accel: np.ndarray | None = None
        self._filtered_gyro: np.ndarray | None = None
        self._next_sample = 0.0
        self._last_feed: float | None = None
        self.samples = 0

    # Fault injection ---------------------------------------------------------------------------

    def inject_errors(self, count: int, code: int = errno.EREMOTEIO) -> None:
        """Make the next ``count`` bus transactions fail with ``code`` (121 NACK, 5 EIO)."""
        self._error_burst.extend([code] * count)

    # I2C interface -------------------------------------------------------------------------------

    def _transaction(self) -> None:
        self.transactions += 1
        if self._error_burst:
            code = self._error_burst.pop(0)
            raise DeviceError(f'I2C transfer failed: [Errno {code}] {errno.errorcode[code]}',
                              code)

    def read_byte(self, register: int) -> int:
        """Return one register, as an I2C single-byte read."""
        self._transaction()
        return self._read(register)

    def write_byte(self, register: int, value: int) -> None:
        """Set one register, as an I2C single-byte write."""
        self._transaction()
        value &= 0xFF
        if register == reg.PWR_MGMT_1 and value & reg.PWR_DEVICE_RESET:
            self._reset()
            return
        if register == reg.USER_CTRL and value & reg.USER_FIFO_RESET:
            self._fifo.clear()
            value &= ~reg.USER_FIFO_RESET  # self-clearing
        if register in (reg.WHO_AM_I, reg.INT_STATUS, reg.FIFO_COUNT_H, reg.FIFO_COUNT_H + 1):
            return  # read-only
        self._regs[register] = value

    def read_block(self, register: int, length: int) -> bytes:
        """Return ``length`` bytes from consecutive registers (FIFO_R_W: successive bytes)."""
        self._transaction()
        if register == reg.FIFO_R_W:
            return bytes(self._read(register) for _ in range(length))
        return bytes(self._read(register + i) for i in range(length))

    def close(self) -> None:
        """Nothing to release on an in-process bus."""

    def _read(self, register: int) -> int:
        if register == reg.FIFO_R_W:
            return self._fifo.popleft() if self._fifo else 0
        if register == reg.FIFO_COUNT_H:
            return len(self._fifo) >> 8
        if register == reg.FIFO_COUNT_H + 1:
            return len(self._fifo) & 0xFF
        value = self._regs[register & 0x7F]
        if register == reg.INT_STATUS:
            self._regs[reg.INT_STATUS] = 0  # cleared by reading
        return value

    # Signal chain --------------------------------------------------------------------------------

    @property
    def asleep(self) -> bool:
        """Return whether the chip is in sleep mode (no samples)."""
        return bool(self._regs[reg.PWR_MGMT_1] & reg.PWR_SLEEP)

    @property
    def sample_rate(self) -> float:
        """Return the configured sample rate (Hz)."""
        return reg.sample_rate(self._regs[reg.SMPLRT_DIV], self._regs[reg.CONFIG])

    def feed(self, t: float, specific_force: np.ndarray, angular_rate: np.ndarray) -> bool:
        """Advance to time ``t`` (s) with the true inputs (m/s^2 and rad/s, sensor axes).

        Returns whether a new sample was taken.
        """
        dt = 0.0 if self._last_feed is None else t - self._last_feed
        self._last_feed = t
        setting = reg.dlpf(self._regs[reg.CONFIG])
        accel_g = np.asarray(specific_force, dtype=float) / reg.STANDARD_GRAVITY
        gyro_dps = np.degrees(np.asarray(angular_rate, dtype=float))
        if self._filtered_accel is None or dt <= 0.0:
            self._filtered_accel, self._filtered_gyro = accel_g.copy(), gyro_dps.copy()
        else:
            a_alpha = 1.0 - math.exp(-2.0 * math.pi * setting.accel_bandwidth * dt)
            g_alpha = 1.0 - math.exp(-2.0 * math.pi * setting.gyro_bandwidth * dt)
            self._filtered_accel += a_alpha * (accel_g - self._filtered_accel)
            self._filtered_gyro += g_alpha * (gyro_dps - self._filtered_gyro)
        if self.asleep or self.stuck or t + 1e-12 < self._next_sample:
            return False
        rate = self.sample_rate
        self._next_sample = max(self._next_sample + 1.0 / rate, t)
        self._take_sample(setting)
        return True

    def _take_sample(self, setting: reg.DlpfSetting) -> None:
        accel_fs = reg.accel_scale((self._regs[reg.ACCEL_CONFIG] >> 3) & 3)
        gyro_fs = reg.gyro_scale((self._regs[reg.GYRO_CONFIG] >> 3) & 3)
        accel_sigma = reg.ACCEL_NOISE_G_PER_SQRT_HZ * math.sqrt(setting.accel_bandwidth)
        gyro_sigma = reg.GYRO_NOISE_DPS_PER_SQRT_HZ * math.sqrt(setting.gyro_bandwidth)
        accel = self._filtered_accel + self.accel_bias + self._rng.normal(0, accel_sigma, 3)
        gyro = self._filtered_gyro + self.gyro_bias + self._rng.normal(0, gyro_sigma, 3)
        counts = np.concatenate([np.round(accel * accel_fs), [0.0], np.round(gyro * gyro_fs)])
        counts[3] = reg.temperature_counts(self.temperature)
        values = np.clip(counts, -32768, 32767).astype(int).tolist()  # saturation
        data = _DATA.pack(*values)
        self._regs[reg.ACCEL_XOUT_H:reg.ACCEL_XOUT_H + reg.DATA_LENGTH] = data
        self._regs[reg.INT_STATUS] |= reg.INT_DATA_RDY
        self.samples += 1
        if self._regs[reg.USER_CTRL] & reg.USER_FIFO_EN:
            self._push_fifo(data)

    def _push_fifo(self, data: bytes) -> None:
        enabled = self._regs[reg.FIFO_EN]
        # FIFO order is by register number: accel, temperature, gyro x, y, z.
        chunk = b''
        if enabled & reg.FIFO_ACCEL:
            chunk += data[0:6]
        if enabled & reg.FIFO_TEMP:
            chunk += data[6:8]
        for bit, start in ((0x40, 8), (0x20, 10), (0x10, 12)):
            if enabled & bit:
                chunk += data[start:start + 2]
        for byte in chunk:
            if len(self._fifo) >= reg.FIFO_SIZE:
                self._fifo.popleft()  # the oldest data is lost, as on the chip
                self._regs[reg.INT_STATUS] |= reg.INT_FIFO_OFLOW
            self._fifo.append(byte)
