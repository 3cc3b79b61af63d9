"""The MPU6050 driver core: settings, counts to SI, the I2C register driver and the serial decoder.

Pure Python over the transports' Protocols (no rclpy): the node in ``nodes/imu_driver.py`` only
wires parameters and topics to it.

* :class:`ImuConfig` holds the chip settings and derives the register values from them: a rate
  the chip cannot make (its sample rate is the gyro output rate over 1 + SMPLRT_DIV) is refused
  with the nearest ones it can.
* :func:`to_si` turns the 14 data bytes' counts into m/s^2, rad/s and degrees C with the register
  map's sensitivities for the configured ranges.
* :class:`Mpu6050` drives the chip over I2C: WHO_AM_I check, reset, wake on the gyro PLL,
  filter, rate and ranges (read back), then either one 14-byte read per data-ready (below
  200 Hz) or FIFO bursts. Every sample is stamped with the time it was taken: the count of
  samples since the FIFO started is the chip's own clock, mapped to host time by the lower
  envelope of when the samples were seen (:class:`~softgrip_ros.devices.clock.DeviceClockMapper`),
  and samples of one burst are back-dated from the newest by the chip's period.
* :class:`ImuFrameDecoder` turns the serial protocol's IMU_RAW frames (or ASCII lines) into the
  same stamped samples, with the microcontroller's timestamps when it sends them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
import math
import struct
import time
from typing import NamedTuple

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.devices import protocol
from softgrip_ros.devices.clock import ArrivalClock, DeviceClockMapper, stamp_burst
from softgrip_ros.devices.transport import SMBUS_BLOCK_MAX, I2CDevice
from softgrip_ros.errors import ConfigError, DeviceError
from softgrip_ros.parameters import Param

#: At and above this rate the FIFO is used: single reads would have to poll too often.
FIFO_MIN_RATE = 200.0
#: FIFO_EN for accelerometer, temperature and the three gyro axes: 14 bytes a sample, in the
#: data registers' order.
FIFO_ALL = reg.FIFO_ACCEL | reg.FIFO_TEMP | reg.FIFO_GYRO
#: Whole samples per block read: SMBus moves at most 32 bytes.
SAMPLES_PER_READ = SMBUS_BLOCK_MAX // reg.DATA_LENGTH
RESET_WAIT = 0.1     # s: the register map's device-reset time
WAKE_WAIT = 0.03     # s: gyro start-up before its PLL clocks the chip
#: How far the chip's sample clock may be from nominal: about +-1 % with the gyro's PLL as its
#: clock source (which the driver selects), doubled for margin.
CHIP_CLOCK_TOLERANCE = 0.02
_DATA = struct.Struct('>7h')
_COUNT = struct.Struct('>H')
DEG = math.pi / 180.0

GYRO_RANGES = tuple(r for r, _ in reg.GYRO_RANGES_DPS.values())    # 250, 500, 1000, 2000
ACCEL_RANGES = tuple(r for r, _ in reg.ACCEL_RANGES_G.values())    # 2, 4, 8, 16


class ImuSample(NamedTuple):
    """One reading in SI units, sensor axes (REP 103): m/s^2, rad/s, degrees C."""

    accel: tuple[float, float, float]
    gyro: tuple[float, float, float]
    temperature: float


class StampedSample(NamedTuple):
    """A sample and the host time it was taken (nanoseconds, the clock the driver was given)."""

    stamp_ns: int
    sample: ImuSample


#: The chip settings as the IMU driver's parameters (softgrip_ros/parameters.py); the driver's
#: ``rate``, ``dlpf``, ``gyro_range`` and ``accel_range``.
CHIP_PARAMETERS = (
    Param('rate', 1000.0, 'sample rate, Hz: the chip makes 1000 / (1 + n) (8000 / (1 + n) '
          'with dlpf 0)', 4.0, 1000.0, read_only=True),
    Param('dlpf', 3, 'DLPF_CFG 0..6 (3: 44 Hz accel, 42 Hz gyro)', 0, 6, read_only=True),
    Param('gyro_range', 250, 'gyro full scale, deg/s: 250, 500, 1000 or 2000', 250, 2000,
          read_only=True),
    Param('accel_range', 2, 'accelerometer full scale, g: 2, 4, 8 or 16', 2, 16,
          read_only=True),
)
_CHIP_DEFAULT = {p.name: p.default for p in CHIP_PARAMETERS}


@dataclass(frozen=True)
class ImuConfig:
    """Chip settings: rate (Hz), DLPF_CFG 0..6, gyro range (deg/s), accelerometer range (g).

    ``fifo`` None picks the FIFO at FIFO_MIN_RATE and above.
    """

    rate: float = _CHIP_DEFAULT['rate']
    dlpf: int = _CHIP_DEFAULT['dlpf']
    gyro_range: int = _CHIP_DEFAULT['gyro_range']
    accel_range: int = _CHIP_DEFAULT['accel_range']
    fifo: bool | None = None
    smplrt_div: int = field(init=False)

    def __post_init__(self) -> None:
        if isinstance(self.dlpf, bool) or self.dlpf not in reg.DLPF:
            raise ConfigError(f'dlpf must be a DLPF_CFG of 0..6, got {self.dlpf!r}')
        if self.gyro_range not in GYRO_RANGES:
            raise ConfigError(f'gyro_range must be one of {GYRO_RANGES} deg/s, got '
                              f'{self.gyro_range!r}')
        if self.accel_range not in ACCEL_RANGES:
            raise ConfigError(f'accel_range must be one of {ACCEL_RANGES} g, got '
                              f'{self.accel_range!r}')
        base = reg.dlpf(self.dlpf).gyro_output_rate
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate)
                and 0.0 < self.rate <= 1000.0):
            raise ConfigError(f'rate must be in (0, 1000] Hz (the accelerometer outputs at '
                              f'most 1 kHz), got {self.rate!r}')
        divider = base / self.rate - 1.0
        nearest = min(max(round(divider), 0), 255)
        if abs(divider - nearest) > 1e-6 or base / (1 + nearest) > 1000.0:
            options = sorted({base / (1 + d) for d in (math.floor(divider), math.ceil(divider))
                              if 0 <= d <= 255 and base / (1 + d) <= 1000.0})
            raise ConfigError(
                f'rate {self.rate:g} Hz is not one the chip makes with dlpf {self.dlpf} '
                f'({base:g} Hz / (1 + SMPLRT_DIV)); nearest: '
                + ', '.join(f'{r:g}' for r in options) + ' Hz')
        object.__setattr__(self, 'smplrt_div', nearest)

    @property
    def use_fifo(self) -> bool:
        """Return whether samples come through the FIFO."""
        return self.rate >= FIFO_MIN_RATE if self.fifo is None else self.fifo

    @property
    def period(self) -> float:
        """Return the sample period (s)."""
        return 1.0 / self.rate

    @property
    def fs_sel(self) -> int:
        """Return GYRO_CONFIG's FS_SEL for the range."""
        return GYRO_RANGES.index(self.gyro_range)

    @property
    def afs_sel(self) -> int:
        """Return ACCEL_CONFIG's AFS_SEL for the range."""
        return ACCEL_RANGES.index(self.accel_range)

    @property
    def accel_per_count(self) -> float:
        """Return m/s^2 per accelerometer count."""
        return reg.STANDARD_GRAVITY / reg.accel_scale(self.afs_sel)

    @property
    def gyro_per_count(self) -> float:
        """Return rad/s per gyro count."""
        return DEG / reg.gyro_scale(self.fs_sel)


def to_si(counts: Sequence[int], config: ImuConfig) -> ImuSample:
    """Return the SI sample of the seven data words (accel x y z, temperature, gyro x y z)."""
    ka, kg = config.accel_per_count, config.gyro_per_count
    ax, ay, az, t, gx, gy, gz = counts
    return ImuSample((ax * ka, ay * ka, az * ka), (gx * kg, gy * kg, gz * kg),
                     reg.temperature_celsius(t))


class WrongDeviceError(DeviceError):
    """The chip at the address answered, but it is not an MPU6050 we were told to accept."""


@dataclass
class DriverStats:
    """Running counts for diagnostics."""

    samples: int = 0
    fifo_overflows: int = 0
    lost_samples: int = 0
    fifo_resets: int = 0
    initialisations: int = 0


class Mpu6050:
    """The register-level driver over one I2C device; see the module docstring.

    ``sleep`` waits out the chip's reset and start-up (tests pass a no-op); ``clock_ns`` is the
    host clock the samples are stamped on.
    """

    def __init__(self, config: ImuConfig, accept_who_am_i: Sequence[int] = (reg.WHO_AM_I_VALUE,),
                 sleep: Callable[[float], None] = time.sleep,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.config = config
        self.accept_who_am_i = tuple(accept_who_am_i)
        self._sleep = sleep
        self._clock_ns = clock_ns
        self.stats = DriverStats()
        self.who_am_i: int | None = None
        self._device: I2CDevice | None = None
        self._period_us = 1e6 / config.rate
        self._scales = (config.accel_per_count, config.gyro_per_count)
        self._restart_clock()

    def _restart_clock(self) -> None:
        # The chip's sample count is its clock; a restarted FIFO starts a new one. Buckets of
        # 0.1 s let the envelope follow the chip's oscillator (within about 1 %) quickly.
        # The device times here are counted, not sent: none can be corrupt, and the fastest
        # read of a bucket is its point (bucket_rank 1).
        self._mapper = DeviceClockMapper(bucket_s=0.1, window_s=5.0,
                                         max_drift=CHIP_CLOCK_TOLERANCE, bucket_rank=1)
        self._index = 0
        self._last_single_ns: int | None = None

    # Set-up ------------------------------------------------------------------------------------

    def initialise(self, device: I2CDevice) -> None:
        """Check, reset and configure the chip on ``device``; raise DeviceError on failure."""
        self._device = None
        who = device.read_byte(reg.WHO_AM_I)
        self.who_am_i = who
        if who not in self.accept_who_am_i:
            raise WrongDeviceError(
                f'the chip answers WHO_AM_I 0x{who:02x}, not 0x68: not an MPU6050 (a clone or '
                'another part); list its value in accept_who_am_i to use it anyway')
        c = self.config
        device.write_byte(reg.PWR_MGMT_1, reg.PWR_DEVICE_RESET)
        self._sleep(RESET_WAIT)
        device.write_byte(reg.PWR_MGMT_1, 0x01)  # awake, clocked by the X gyro's PLL
        self._sleep(WAKE_WAIT)
        wanted = bytes((c.smplrt_div, c.dlpf, c.fs_sel << 3, c.afs_sel << 3))
        for register, value in zip(range(reg.SMPLRT_DIV, reg.ACCEL_CONFIG + 1), wanted):
            device.write_byte(register, value)
        # Read back: a write lost to bus noise would otherwise mean silently wrong units.
        got = device.read_block(reg.SMPLRT_DIV, 4)
        if got != wanted:
            raise DeviceError(f'configuration did not take: wrote {wanted.hex()} to 0x19..0x1c, '
                              f'read back {bytes(got).hex()}')
        if device.read_byte(reg.PWR_MGMT_1) & reg.PWR_SLEEP:
            raise DeviceError('the chip stayed asleep after the wake-up write')
        # The status bits this driver polls (data ready, FIFO overflow) are those of enabled
        # interrupt sources: enable both, whatever the INT pin is wired to.
        device.write_byte(reg.INT_ENABLE, reg.INT_DATA_RDY | reg.INT_FIFO_OFLOW)
        if c.use_fifo:
            device.write_byte(reg.USER_CTRL, reg.USER_FIFO_RESET)
            device.write_byte(reg.USER_CTRL, reg.USER_FIFO_EN)
            device.write_byte(reg.FIFO_EN, FIFO_ALL)
        else:
            device.read_byte(reg.INT_STATUS)  # clear a stale data-ready
        self._restart_clock()
        self._device = device
        self.stats.initialisations += 1

    def reset_fifo(self) -> None:
        """Empty the FIFO and start its sample clock again (after an overflow or a failed read)."""
        device = self._require()
        device.write_byte(reg.USER_CTRL, reg.USER_FIFO_EN | reg.USER_FIFO_RESET)
        self.stats.fifo_resets += 1
        self._restart_clock()

    def _require(self) -> I2CDevice:
        if self._device is None:
            raise DeviceError('the MPU6050 is not initialised')
        return self._device

    # Reading -----------------------------------------------------------------------------------

    def read(self) -> list[StampedSample]:
        """Return the samples taken since the last call, oldest first, each stamped.

        Raises DeviceError when a transfer fails; then nothing of this call is returned (in
        FIFO mode the FIFO's alignment is unknown: reset it with :meth:`reset_fifo`).
        """
        return self._read_fifo() if self.config.use_fifo else self._read_single()

    def _read_single(self) -> list[StampedSample]:
        device = self._require()
        before = self._clock_ns()
        if not device.read_byte(reg.INT_STATUS) & reg.INT_DATA_RDY:
            return []
        data = device.read_block(reg.ACCEL_XOUT_H, reg.DATA_LENGTH)
        after = self._clock_ns()
        # Polls come about twice a period, dithered, so the gap between two reads of fresh
        # data is 0.25 to 1.75 periods with nothing lost. Only a gap past 2.5 periods surely
        # skipped samples (their registers were overwritten). How many is known to within one,
        # so the chip's clock is started again rather than moved on by a guess.
        if self._last_single_ns is not None:
            gap = (after - self._last_single_ns) / (self._period_us * 1e3)
            if gap > 2.5:
                self.stats.lost_samples += round(gap) - 1
                self._restart_clock()
        self._last_single_ns = after
        self._index += 1
        stamp = self._stamp_newest(before, after)
        self.stats.samples += 1
        return [StampedSample(stamp, self._convert(data, 0))]

    def _read_fifo(self) -> list[StampedSample]:
        device = self._require()
        status = device.read_byte(reg.INT_STATUS)
        before = self._clock_ns()
        (count,) = _COUNT.unpack(device.read_block(reg.FIFO_COUNT_H, 2))
        after = self._clock_ns()
        if status & reg.INT_FIFO_OFLOW or count > reg.FIFO_SIZE - reg.DATA_LENGTH:
            # Full: the oldest bytes are gone and the 14-byte alignment with them.
            self.stats.fifo_overflows += 1
            self.stats.lost_samples += count // reg.DATA_LENGTH
            self.reset_fifo()
            return []
        n = count // reg.DATA_LENGTH
        if n == 0:
            return []
        chunks = []
        for start in range(0, n, SAMPLES_PER_READ):
            take = min(SAMPLES_PER_READ, n - start)
            chunks.append(device.read_block(reg.FIFO_R_W, take * reg.DATA_LENGTH))
        data = b''.join(chunks)
        self._index += n
        newest = self._stamp_newest(before, after)
        period_ns = self._period_us * 1e3 * (1.0 + self._mapper.drift_ppm * 1e-6)
        self.stats.samples += n
        return [StampedSample(newest - round((n - 1 - i) * period_ns),
                              self._convert(data, i * reg.DATA_LENGTH)) for i in range(n)]

    def _stamp_newest(self, before_ns: int, after_ns: int) -> int:
        # The newest sample was taken before the count was latched, somewhere in the transfer:
        # its midpoint is what the envelope fit sees as "arrival".
        device_us = round(self._index * self._period_us) % protocol.TIME_MODULO
        stamp = self._mapper.stamp((before_ns + after_ns) // 2, device_us)
        # Hard bounds whatever the fit says (it needs a few buckets to learn the chip's
        # oscillator, which may be off by a per cent): the newest sample cannot have been
        # taken after it was counted, nor a whole period before the count began (the next
        # one would have been counted too).
        return min(max(stamp, before_ns - round(self._period_us * 1e3)), after_ns)

    def _convert(self, data: bytes, offset: int) -> ImuSample:
        ka, kg = self._scales
        ax, ay, az, t, gx, gy, gz = _DATA.unpack_from(data, offset)
        return ImuSample((ax * ka, ay * ka, az * ka), (gx * kg, gy * kg, gz * kg),
                         t / 340.0 + 36.53)


class ImuFrameDecoder:
    """IMU_RAW frames (or ASCII lines) from a microcontroller into stamped SI samples.

    Frames carry the board's micros() at sampling: those map to host time through
    :class:`DeviceClockMapper` (``latency_s`` is the USB floor no timestamp reveals). Lines
    without a timestamp are stamped on arrival less ``latency_s``.
    """

    def __init__(self, config: ImuConfig, latency_s: float = 0.0,
                 device_timestamps: bool = True) -> None:
        self.config = config
        self.clock = (DeviceClockMapper(latency_s, period_s=1.0 / config.rate)
                      if device_timestamps else ArrivalClock(latency_s))
        self.stats = protocol.DecoderStats()
        self._period_ns = round(1e9 / config.rate)
        self._boot = protocol.BootWatch()

    def reset(self) -> None:
        """Start the device clock's estimate again (the link dropped)."""
        if isinstance(self.clock, DeviceClockMapper):
            self.clock.reset()

    def decode(self, frames: Sequence[protocol.Frame], arrival_ns: int) -> list[StampedSample]:
        """Return the samples among ``frames`` (which arrived at ``arrival_ns``), stamped."""
        out: list[StampedSample] = []
        samples, times = [], []
        for frame in frames:
            message = frame.message
            if isinstance(message, protocol.ImuRaw):  # a frame, or an ASCII line's values
                samples.append(to_si((*message.accel, message.temperature, *message.gyro),
                                     self.config))
                times.append(frame.device_time_us)
            else:
                self.stats.note(message)
                if self._boot.rebooted(message) and isinstance(self.clock, DeviceClockMapper):
                    # What came before the boot is stamped on the old clock, then it restarts.
                    out += self._stamped(arrival_ns, times, samples)
                    samples, times = [], []
                    self.clock.reset()
        out += self._stamped(arrival_ns, times, samples)
        self.stats.samples += len(out)
        return out

    def _stamped(self, arrival_ns: int, times: list[int | None],
                 samples: list[ImuSample]) -> list[StampedSample]:
        return [StampedSample(stamp, sample) for stamp, sample
                in zip(stamp_burst(self.clock, arrival_ns, times, self._period_ns), samples)]
