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

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.errors import DeviceError

_DATA = struct.Struct('>7h')
#: Samples of noise drawn per numpy call: one call per sample would cost more than the sample.
NOISE_BLOCK = 256


class Mpu6050Emulator:
    """The chip's registers and signal chain; see the module docstring."""

    def __init__(self, seed: int = 0, gyro_bias_dps: float = 1.0, accel_bias_g: float = 0.02,
                 temperature: float = 25.0) -> None:
        self._rng = np.random.default_rng(seed)
        # A part's zero-rate and zero-g offsets: fixed for its life, different per part.
        self.gyro_bias = self._rng.normal(0.0, gyro_bias_dps, 3)
        self.accel_bias = self._rng.normal(0.0, accel_bias_g, 3)
        self._bias = self.accel_bias.tolist() + self.gyro_bias.tolist()
        self.temperature = temperature
        self.stuck = False
        self._error_burst: list[int] = []
        self._noise: list[float] = []
        self._noise_at = 0
        self._break_fifo_after: int | None = None
        self._temperature_key: float | None = None
        self._temperature_value = 0
        self.transactions = 0
        self._reset()

    def _reset(self) -> None:
        self._regs = bytearray(128)
        self._regs[reg.PWR_MGMT_1] = reg.PWR_SLEEP  # the chip wakes up asleep
        self._regs[reg.WHO_AM_I] = reg.WHO_AM_I_VALUE
        self._fifo: deque[int] = deque()
        self._filtered: list[float] | None = None  # accel in g, gyro in deg/s
        self._alpha_key: tuple | None = None
        self._alphas = (1.0, 1.0)
        self._chain_key: tuple | None = None
        self._chain_value: tuple = ()
        self._config_key: tuple | None = None
        self._next_sample = 0.0
        self._last_feed: float | None = None
        self.samples = 0

    def set_bias(self, accel_g: tuple[float, float, float],
                 gyro_dps: tuple[float, float, float]) -> None:
        """Give the part these zero-g (g) and zero-rate (deg/s) offsets instead of its own."""
        self.accel_bias = np.array(accel_g, dtype=float)
        self.gyro_bias = np.array(gyro_dps, dtype=float)
        self._bias = self.accel_bias.tolist() + self.gyro_bias.tolist()

    # Fault injection ---------------------------------------------------------------------------

    def inject_errors(self, count: int, code: int = errno.EREMOTEIO) -> None:
        """Make the next ``count`` bus transactions fail with ``code`` (121 NACK, 5 EIO)."""
        self._error_burst.extend([code] * count)

    def break_next_fifo_read(self, after_bytes: int) -> None:
        """Make the next FIFO_R_W read fail with EIO after taking ``after_bytes`` from the FIFO.

        What a transfer cut short by noise does on the real bus: the bytes already clocked
        out are gone, and the FIFO's 14-byte alignment with them.
        """
        self._break_fifo_after = after_bytes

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
            if self._break_fifo_after is not None:
                taken, self._break_fifo_after = self._break_fifo_after, None
                for _ in range(min(taken, length)):
                    self._read(register)
                raise DeviceError(f'I2C transfer failed: [Errno {errno.EIO}] EIO', errno.EIO)
            return bytes(self._read(register) for _ in range(length))
        end = register + length
        if end <= reg.INT_STATUS or (register > reg.INT_STATUS and end <= reg.FIFO_COUNT_H):
            return bytes(self._regs[register:end])  # plain registers: one slice
        return bytes(self._read(register + i) for i in range(length))

    def data_registers(self) -> bytes:
        """Return the 14 data bytes as they are now, without a bus transaction (for tests)."""
        return bytes(self._regs[reg.ACCEL_XOUT_H:reg.ACCEL_XOUT_H + reg.DATA_LENGTH])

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

    def feed(self, t: float, specific_force: np.ndarray | tuple,
             angular_rate: np.ndarray | tuple) -> bool:
        """Advance to time ``t`` (s) with the true inputs (m/s^2 and rad/s, sensor axes).

        Returns whether a new sample was taken. Plain floats throughout: this runs at the
        physics rate, where numpy's per-call cost would dominate three-element work.
        """
        dt = 0.0 if self._last_feed is None else t - self._last_feed
        self._last_feed = t
        config = (self._regs[reg.CONFIG], self._regs[reg.SMPLRT_DIV])
        if config != self._config_key:
            self._config_key = config
            self._setting = reg.dlpf(config[0])
            self._period = 1.0 / reg.sample_rate(config[1], config[0])
        setting = self._setting
        fx, fy, fz = specific_force
        rx, ry, rz = angular_rate
        g, deg = 1.0 / reg.STANDARD_GRAVITY, 180.0 / math.pi
        filtered = self._filtered
        if filtered is None or dt <= 0.0:
            self._filtered = [fx * g, fy * g, fz * g, rx * deg, ry * deg, rz * deg]
        else:
            if (setting, dt) != self._alpha_key:
                self._alpha_key = (setting, dt)
                self._alphas = (1.0 - math.exp(-2.0 * math.pi * setting.accel_bandwidth * dt),
                                1.0 - math.exp(-2.0 * math.pi * setting.gyro_bandwidth * dt))
            a, b = self._alphas
            # Written out: a comprehension over six zipped lists costs twice as much.
            filtered[0] += a * (fx * g - filtered[0])
            filtered[1] += a * (fy * g - filtered[1])
            filtered[2] += a * (fz * g - filtered[2])
            filtered[3] += b * (rx * deg - filtered[3])
            filtered[4] += b * (ry * deg - filtered[4])
            filtered[5] += b * (rz * deg - filtered[5])
        if self.asleep or t + 1e-12 < self._next_sample:
            return False
        self._next_sample = max(self._next_sample + self._period, t)
        if self.stuck:
            # A stuck sensor keeps signalling new samples, with the same values every time.
            self._regs[reg.INT_STATUS] |= reg.INT_DATA_RDY
            return True
        self._take_sample(setting)
        return True

    def _chain(self, setting: reg.DlpfSetting) -> tuple:
        """Return ((accel, gyro) noise sigma, (accel, gyro) counts per unit), cached."""
        key = (setting, self._regs[reg.ACCEL_CONFIG], self._regs[reg.GYRO_CONFIG])
        if key != self._chain_key:
            accel_fs = reg.accel_scale((self._regs[reg.ACCEL_CONFIG] >> 3) & 3)
            gyro_fs = reg.gyro_scale((self._regs[reg.GYRO_CONFIG] >> 3) & 3)
            accel_sigma = reg.ACCEL_NOISE_G_PER_SQRT_HZ * math.sqrt(setting.accel_bandwidth)
            gyro_sigma = reg.GYRO_NOISE_DPS_PER_SQRT_HZ * math.sqrt(setting.gyro_bandwidth)
            self._chain_key = key
            self._chain_value = ((accel_sigma, gyro_sigma), (accel_fs, gyro_fs))
        return self._chain_value

    def _temperature_counts(self) -> int:
        """Return TEMP_OUT for the current temperature (cached: it seldom changes)."""
        if self.temperature != self._temperature_key:
            self._temperature_key = self.temperature
            self._temperature_value = reg.temperature_counts(self.temperature)
        return self._temperature_value

    def _next_noise(self) -> list[float]:
        """Return six standard normal draws, from blocks drawn ahead (one numpy call each)."""
        if self._noise_at >= len(self._noise):
            self._noise = self._rng.standard_normal(6 * NOISE_BLOCK).tolist()
            self._noise_at = 0
        i = self._noise_at
        self._noise_at = i + 6
        return self._noise[i:i + 6]

    def _take_sample(self, setting: reg.DlpfSetting) -> None:
        (sa, sg), (ka, kg) = self._chain(setting)
        z = self._next_noise()
        f, b = self._filtered, self._bias
        counts = (round((f[0] + b[0] + sa * z[0]) * ka), round((f[1] + b[1] + sa * z[1]) * ka),
                  round((f[2] + b[2] + sa * z[2]) * ka), self._temperature_counts(),
                  round((f[3] + b[3] + sg * z[3]) * kg), round((f[4] + b[4] + sg * z[4]) * kg),
                  round((f[5] + b[5] + sg * z[5]) * kg))
        if min(counts) < -32768 or max(counts) > 32767:
            # Saturation at the full-scale range, as the chip's counts clip.
            counts = tuple(min(max(c, -32768), 32767) for c in counts)
        data = _DATA.pack(*counts)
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
