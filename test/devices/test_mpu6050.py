"""The MPU6050 driver core without ROS: settings, conversions, the register driver, the decoder."""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.devices import protocol
from softgrip_ros.devices.mpu6050 import (
    ImuConfig,
    ImuFrameDecoder,
    Mpu6050,
    WrongDeviceError,
    to_si,
)
from softgrip_ros.errors import ConfigError, DeviceError
from softgrip_ros.sim.mpu6050 import Mpu6050Emulator

G = 9.80665
RESTING = ((0.0, 0.0, G), (0.0, 0.0, 0.0))


class Clock:
    """A host clock the test moves by hand (ns)."""

    def __init__(self) -> None:
        self.origin = 1_000_000_000_000
        self.ns = self.origin

    def __call__(self) -> int:
        return self.ns


def driver_on(chip: Mpu6050Emulator, rate: float = 1000.0, **kwargs):
    clock = Clock()
    driver = Mpu6050(ImuConfig(rate=rate, **kwargs), sleep=lambda s: None, clock_ns=clock)
    driver.initialise(chip)
    return driver, clock


def run_chip(chip, clock, t0: float, steps: int, dt: float = 0.001,
             host_per_chip: float = 1.0) -> list[tuple[int, bytes]]:
    """Feed the chip ``steps`` steps from chip time t0; return (host ns, bytes) per sample.

    ``host_per_chip`` is how fast host time runs against the chip's (1.01: its oscillator is
    1 % slow).
    """
    log = []
    for k in range(1, steps + 1):
        t = t0 + k * dt
        before = chip.samples
        chip.feed(t, *RESTING)
        clock.ns = clock.origin + round(t * host_per_chip * 1e9)
        if chip.samples != before:
            log.append((clock.ns, chip.data_registers()))
    return log


@pytest.mark.parametrize('fs_sel, dps, per_dps', [(0, 250, 131.0), (1, 500, 65.5),
                                                   (2, 1000, 32.8), (3, 2000, 16.4)])
def test_gyro_counts_convert_exactly_for_every_range(fs_sel, dps, per_dps):
    config = ImuConfig(gyro_range=dps)
    assert config.fs_sel == fs_sel
    sample = to_si((0, 0, 0, 0, round(per_dps * 10), -round(per_dps * 10), 0), config)
    # The register map's sensitivity: per_dps LSB per deg/s, in rad/s (REP 103).
    expected = round(per_dps * 10) / per_dps * math.pi / 180.0
    assert sample.gyro == pytest.approx((expected, -expected, 0.0), rel=1e-12)


@pytest.mark.parametrize('afs_sel, g, per_g', [(0, 2, 16384), (1, 4, 8192), (2, 8, 4096),
                                                (3, 16, 2048)])
def test_accel_counts_convert_exactly_for_every_range(afs_sel, g, per_g):
    config = ImuConfig(accel_range=g)
    assert config.afs_sel == afs_sel
    sample = to_si((per_g, -2 * per_g, 0, 0, 0, 0, 0), config)
    assert sample.accel == pytest.approx((G, -2 * G, 0.0), rel=1e-12)


def test_temperature_is_raw_over_340_plus_36_53():
    assert to_si((0, 0, 0, 0, 0, 0, 0), ImuConfig()).temperature == pytest.approx(36.53)
    assert to_si((0, 0, 0, -3400, 0, 0, 0), ImuConfig()).temperature == pytest.approx(26.53)


@pytest.mark.parametrize('rate, dlpf, divider', [(1000.0, 3, 0), (500.0, 3, 1), (200.0, 1, 4),
                                                 (100.0, 6, 9), (1000.0, 0, 7),
                                                 (500.0, 0, 15)])
def test_rates_the_chip_makes_set_its_divider(rate, dlpf, divider):
    assert ImuConfig(rate=rate, dlpf=dlpf).smplrt_div == divider


@pytest.mark.parametrize('kwargs, message', [
    ({'rate': 300.0}, r'300 Hz is not one the chip makes.*nearest: 250, 333\.333 Hz'),
    ({'rate': 2000.0}, r'rate must be in \(0, 1000\]'),
    ({'rate': math.nan}, 'rate must be'),
    ({'dlpf': 7}, 'dlpf must be'),
    ({'gyro_range': 300}, 'gyro_range must be one of'),
    ({'accel_range': 3}, 'accel_range must be one of'),
])
def test_settings_the_chip_cannot_take_are_refused_with_a_reason(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ImuConfig(**kwargs)


def test_initialise_configures_the_chip_and_reads_the_settings_back():
    chip = Mpu6050Emulator(seed=1)
    driver, _ = driver_on(chip, rate=500.0, dlpf=2, gyro_range=1000, accel_range=8)
    assert chip.read_byte(reg.PWR_MGMT_1) == 0x01  # awake on the gyro PLL
    assert chip.read_byte(reg.SMPLRT_DIV) == 1
    assert chip.read_byte(reg.CONFIG) == 2
    assert chip.read_byte(reg.GYRO_CONFIG) == 2 << 3
    assert chip.read_byte(reg.ACCEL_CONFIG) == 2 << 3
    assert chip.read_byte(reg.USER_CTRL) & reg.USER_FIFO_EN
    assert chip.read_byte(reg.FIFO_EN) == 0xF8
    assert chip.read_byte(reg.INT_ENABLE) == reg.INT_DATA_RDY | reg.INT_FIFO_OFLOW
    assert driver.stats.initialisations == 1


def test_a_clone_is_refused_unless_its_who_am_i_is_accepted():
    chip = Mpu6050Emulator()
    chip._regs[reg.WHO_AM_I] = 0x72  # what some clones answer
    driver = Mpu6050(ImuConfig(), sleep=lambda s: None)
    with pytest.raises(WrongDeviceError, match='WHO_AM_I 0x72.*accept_who_am_i'):
        driver.initialise(chip)
    Mpu6050(ImuConfig(), accept_who_am_i=(0x68, 0x72), sleep=lambda s: None).initialise(chip)


@pytest.mark.parametrize('host_per_chip', [1.0, 1.01, 0.99])
def test_fifo_bursts_are_every_sample_in_order_stamped_at_sample_time(host_per_chip):
    chip = Mpu6050Emulator(seed=2)
    driver, clock = driver_on(chip)
    truth, got = [], []
    t = 0.0
    for poll in range(300):  # 3 s of polls every 10 ms, each some way after a sample
        truth += run_chip(chip, clock, t, 10, host_per_chip=host_per_chip)
        t += 0.010
        clock.ns += 50_000 + (poll * 137_000) % 900_000
        got += driver.read()
    by_bytes = {data: ns for ns, data in truth}
    assert len(got) == len(truth) == 3000
    config = ImuConfig()
    errors = []
    for (stamp, sample), (true_ns, data) in zip(got, truth):
        # The very sample: its values are the chip's bytes converted.
        words = protocol.ImuRaw.unpack(data)
        assert sample == to_si((*words.accel, words.temperature, *words.gyro), config)
        assert by_bytes[data] == true_ns
        errors.append(abs(stamp - true_ns))
    # Within one sample period from the start, even on a chip 1 % off; once the envelope
    # has learnt its clock, within a fifth of one.
    assert max(errors) <= 1_000_000
    assert max(errors[-1000:]) < 200_000


def test_an_overflowing_fifo_is_reset_and_its_loss_counted():
    chip = Mpu6050Emulator(seed=3)
    driver, clock = driver_on(chip)
    run_chip(chip, clock, 0.0, 120)  # 120 samples: more than the 73 that fit
    assert driver.read() == []
    assert driver.stats.fifo_overflows == 1 and driver.stats.lost_samples >= 70
    run_chip(chip, clock, 0.12, 5)
    assert len(driver.read()) == 5  # aligned again after the reset


def test_a_failed_read_returns_nothing_of_its_burst():
    chip = Mpu6050Emulator(seed=4)
    driver, clock = driver_on(chip)
    run_chip(chip, clock, 0.0, 6)
    chip.inject_errors(1, errno.EREMOTEIO)
    with pytest.raises(DeviceError, match='Errno 121'):
        driver.read()
    driver.reset_fifo()
    run_chip(chip, clock, 0.006, 4)
    assert len(driver.read()) == 4


def test_below_200_hz_each_data_ready_is_read_once():
    chip = Mpu6050Emulator(seed=5)
    driver, clock = driver_on(chip, rate=100.0)
    assert not chip.read_byte(reg.USER_CTRL) & reg.USER_FIFO_EN
    samples = []
    t = 0.0
    for _ in range(100):  # polls every 5 ms, twice per sample
        run_chip(chip, clock, t, 5)
        t += 0.005
        samples += driver.read()
    assert 49 <= len(samples) <= 51
    accel = [s.sample.accel[2] for s in samples]
    assert sum(accel) / len(accel) == pytest.approx(G, abs=0.3)


def single_reads(late_every: int = 0, seconds: float = 20.0):
    """Poll a 100 Hz chip as the node does (3 to 7 ms apart), some polls late.

    Every ``late_every``-th poll comes 35 ms late. Returns the driver and the stamp error of
    every sample read (ns).
    """
    chip = Mpu6050Emulator(seed=6)
    driver, clock = driver_on(chip, rate=100.0)
    dither = np.random.default_rng(1)
    truth, got = [], []
    t, poll = 0.0, 0
    while t < seconds:
        poll += 1
        steps = 35 if late_every and poll % late_every == 0 else int(dither.integers(3, 8))
        truth += run_chip(chip, clock, t, steps)
        t += steps * 0.001
        got += driver.read()
    by_bytes = {data: ns for ns, data in truth}
    return driver, np.array([abs(s.stamp_ns - by_bytes[_bytes_of(s.sample)]) for s in got])


def test_below_200_hz_dithered_polls_lose_nothing_and_stamp_at_sample_time():
    driver, errors = single_reads()
    assert driver.stats.lost_samples == 0
    assert np.percentile(errors, 50) < 1_000_000  # a tenth of the 10 ms period


def test_below_200_hz_a_late_poll_counts_the_samples_it_missed():
    driver, errors = single_reads(late_every=50)
    polls = 20.0 / 0.005
    assert driver.stats.lost_samples >= polls / 50 * 2  # 35 ms late: three samples, two lost
    assert np.percentile(errors, 50) < 1_000_000


def _bytes_of(sample) -> bytes:
    ka, kg = ImuConfig().accel_per_count, ImuConfig().gyro_per_count
    words = [round(v / ka) for v in sample.accel] + [round((sample.temperature - 36.53) * 340)]
    words += [round(v / kg) for v in sample.gyro]
    return b''.join(w.to_bytes(2, 'big', signed=True) for w in words)


def test_the_decoder_stamps_frames_by_device_time_and_counts_device_errors():
    decoder = ImuFrameDecoder(ImuConfig())
    frames = [protocol.Frame(protocol.ImuRaw((0, 0, 16384), 0, (131, 0, 0)), k, 5_000 + 1000 * k)
              for k in range(3)]
    frames.append(protocol.Frame(protocol.ErrorReport(1, 7), 3, 9_000))
    out = decoder.decode(frames, arrival_ns=10_000_000)
    assert [s.sample.accel[2] for s in out] == [pytest.approx(G)] * 3
    assert out[0].sample.gyro[0] == pytest.approx(math.radians(1.0))
    # Device microseconds keep their spacing on the host clock.
    assert [b.stamp_ns - a.stamp_ns for a, b in zip(out, out[1:])] == [1_000_000] * 2
    assert decoder.stats.device_errors == 1


def test_ascii_lines_without_timestamps_are_stamped_on_arrival_and_back_dated():
    decoder = ImuFrameDecoder(ImuConfig(), latency_s=0.002, device_timestamps=False)
    parser = protocol.AsciiParser('imu')
    out = decoder.decode(parser.feed(b'0,0,16384,0,0,0,0\n'), arrival_ns=50_000_000)
    assert out[0].stamp_ns == 48_000_000
    # Three lines in one read: the newest on arrival, the others a period apart before it.
    out = decoder.decode(parser.feed(b'0,0,1,0,0,0,0\n0,0,2,0,0,0,0\n0,0,3,0,0,0,0\n'),
                         arrival_ns=60_000_000)
    assert [s.stamp_ns for s in out] == [56_000_000, 57_000_000, 58_000_000]


def test_the_frame_decoder_restarts_its_clock_on_a_boot_heartbeat_and_on_a_reconnection():
    decoder = ImuFrameDecoder(ImuConfig())
    booted = protocol.Frame(protocol.Heartbeat(protocol.Heartbeat.STATE_BOOT, 1, 0), 0, 500)
    decoder.decode([booted], arrival_ns=10**12)
    decoder.reset()
    assert decoder.clock.resets == 2
