"""The MPU6050 emulator, read through its registers as the driver will read them."""

from __future__ import annotations

import errno
import math
import struct

import numpy as np
import pytest

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.errors import DeviceError
from softgrip_ros.sim.mpu6050 import Mpu6050Emulator

G = reg.STANDARD_GRAVITY


def awake(**kwargs) -> Mpu6050Emulator:
    chip = Mpu6050Emulator(gyro_bias_dps=0.0, accel_bias_g=0.0, **kwargs)
    chip.write_byte(reg.PWR_MGMT_1, 0x01)  # wake, PLL with gyro X clock
    chip.write_byte(reg.CONFIG, 3)         # DLPF 44 Hz: 1 kHz gyro output rate
    return chip


def run(chip, seconds, force=(0.0, 0.0, G), rate=(0.0, 0.0, 0.0), hz=1000.0, start=0.0):
    samples = []
    for k in range(int(seconds * hz)):
        if chip.feed(start + k / hz, np.array(force), np.array(rate)):
            samples.append(struct.unpack('>7h', chip.read_block(reg.ACCEL_XOUT_H, 14)))
    return np.array(samples)


def test_identity_and_power_on_state():
    chip = Mpu6050Emulator()
    assert chip.read_byte(reg.WHO_AM_I) == 0x68
    assert chip.read_byte(reg.PWR_MGMT_1) == reg.PWR_SLEEP
    assert len(run(chip, 0.1)) == 0  # asleep: no samples
    chip.write_byte(reg.PWR_MGMT_1, 0)
    assert len(run(chip, 0.1, start=1.0)) > 0


def test_counts_scale_with_the_configured_ranges():
    chip = awake(seed=1)
    data = run(chip, 0.5, force=(0.0, 0.0, G), rate=(0.0, 0.0, 1.0))
    assert data[100:, 2].mean() == pytest.approx(16384, abs=30)       # 1 g at +-2 g
    assert data[100:, 6].mean() == pytest.approx(math.degrees(1.0) * 131, abs=10)
    assert data[0, 3] == reg.temperature_counts(25.0)
    assert reg.temperature_celsius(data[0, 3]) == pytest.approx(25.0, abs=0.01)
    chip.write_byte(reg.ACCEL_CONFIG, 2 << 3)  # +-8 g
    chip.write_byte(reg.GYRO_CONFIG, 3 << 3)   # +-2000 deg/s
    data = run(chip, 0.3, force=(0.0, 0.0, G), rate=(0.0, 0.0, 1.0), start=1.0)
    assert data[100:, 2].mean() == pytest.approx(4096, abs=10)
    assert data[100:, 6].mean() == pytest.approx(math.degrees(1.0) * 16.4, abs=3)


def test_noise_follows_the_spectral_density():
    chip = awake(seed=2)
    data = run(chip, 2.0)
    sigma_counts = reg.ACCEL_NOISE_G_PER_SQRT_HZ * math.sqrt(44.0) * 16384
    assert data[200:, 2].std() == pytest.approx(sigma_counts, rel=0.15)


def test_outputs_saturate_at_full_scale():
    chip = awake()
    data = run(chip, 0.2, force=(40.0 * G, 0.0, 0.0), rate=(10.0, -10.0, 0.0))
    assert data[-1, 0] == 32767 and data[-1, 4] == 32767 and data[-1, 5] == -32768


@pytest.mark.parametrize('dlpf_cfg, divider, expected', [(3, 0, 1000), (3, 9, 100), (0, 7, 1000),
                                                          (1, 4, 200)])
def test_sample_rate_is_gyro_output_rate_over_one_plus_divider(dlpf_cfg, divider, expected):
    chip = awake()
    chip.write_byte(reg.CONFIG, dlpf_cfg)
    chip.write_byte(reg.SMPLRT_DIV, divider)
    assert chip.sample_rate == expected
    assert len(run(chip, 1.0)) == pytest.approx(expected, abs=1)


def test_the_low_pass_filter_delays_a_step_by_its_bandwidth():
    chip = awake()
    run(chip, 0.2)
    data = run(chip, 0.05, rate=(0.0, 0.0, 1.0), start=0.2)
    final = math.degrees(1.0) * 131
    tau = 1.0 / (2 * math.pi * 42.0)  # gyro bandwidth of DLPF 3
    reached = int(np.argmax(data[:, 6] > 0.632 * final))
    assert reached / 1000.0 == pytest.approx(tau, abs=0.0015)


def test_fifo_fills_in_register_order_and_overflows_losing_the_oldest():
    chip = awake(seed=3)
    chip.write_byte(reg.FIFO_EN, reg.FIFO_ACCEL | reg.FIFO_GYRO)
    chip.write_byte(reg.USER_CTRL, reg.USER_FIFO_EN)
    data = run(chip, 0.01)
    count = (chip.read_byte(reg.FIFO_COUNT_H) << 8) | chip.read_byte(reg.FIFO_COUNT_H + 1)
    assert count == 12 * len(data)
    first = struct.unpack('>6h', chip.read_block(reg.FIFO_R_W, 12))
    assert first == tuple(data[0, [0, 1, 2, 4, 5, 6]])
    run(chip, 0.2, start=1.0)
    count = (chip.read_byte(reg.FIFO_COUNT_H) << 8) | chip.read_byte(reg.FIFO_COUNT_H + 1)
    assert count == reg.FIFO_SIZE
    assert chip.read_byte(reg.INT_STATUS) & reg.INT_FIFO_OFLOW
    assert chip.read_byte(reg.INT_STATUS) == 0  # cleared by the read
    chip.write_byte(reg.USER_CTRL, reg.USER_FIFO_EN | reg.USER_FIFO_RESET)
    assert chip.read_byte(reg.FIFO_COUNT_H + 1) == 0
    assert chip.read_byte(reg.USER_CTRL) == reg.USER_FIFO_EN


def test_device_reset_restores_power_on_defaults():
    chip = awake()
    chip.write_byte(reg.GYRO_CONFIG, 3 << 3)
    chip.write_byte(reg.PWR_MGMT_1, reg.PWR_DEVICE_RESET)
    assert chip.read_byte(reg.PWR_MGMT_1) == reg.PWR_SLEEP
    assert chip.read_byte(reg.GYRO_CONFIG) == 0


def test_error_bursts_and_a_stuck_sensor_can_be_injected():
    chip = awake()
    chip.inject_errors(3, errno.EREMOTEIO)
    for _ in range(3):
        with pytest.raises(DeviceError) as info:
            chip.read_block(reg.ACCEL_XOUT_H, 14)
        assert info.value.errno == errno.EREMOTEIO
    assert chip.read_byte(reg.WHO_AM_I) == 0x68
    run(chip, 0.05)
    chip.stuck = True
    before = chip.read_block(reg.ACCEL_XOUT_H, 14)
    run(chip, 0.05, force=(G, 0.0, 0.0), start=1.0)
    assert chip.read_block(reg.ACCEL_XOUT_H, 14) == before


def test_the_same_seed_gives_the_same_part():
    a, b, c = Mpu6050Emulator(seed=7), Mpu6050Emulator(seed=7), Mpu6050Emulator(seed=8)
    assert np.array_equal(a.gyro_bias, b.gyro_bias)
    assert not np.array_equal(a.gyro_bias, c.gyro_bias)
    for chip in (a, b):
        chip.write_byte(reg.PWR_MGMT_1, 0)
    assert np.array_equal(run(a, 0.05), run(b, 0.05))
