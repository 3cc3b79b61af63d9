"""Clock mapping: device timestamps to host time, through USB jitter, drift and wraps."""

from __future__ import annotations

import numpy as np
import pytest

from softgrip_ros.devices.clock import (
    TIME_MODULO,
    ArrivalClock,
    DeviceClockMapper,
    envelope_slope,
    stamp_burst,
)
from softgrip_ros.errors import ConfigError


def simulate(mapper, rate_hz, seconds, offset_ns, drift, jitter_s, start_us=0, seed=0):
    """Feed samples taken at rate_hz, late by uniform(0, jitter_s); return stamp errors."""
    rng = np.random.default_rng(seed)
    errors = []
    for k in range(int(rate_hz * seconds)):
        device_us = start_us + k * 1e6 / rate_hz
        taken_ns = offset_ns + device_us * 1000.0 * (1.0 + drift)
        arrival_ns = int(taken_ns + rng.uniform(0.0, jitter_s) * 1e9)
        stamp = mapper.stamp(arrival_ns, int(device_us) % TIME_MODULO)
        errors.append(stamp - taken_ns)
    return np.abs(np.array(errors)) / 1e6  # ms


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_a_known_offset_and_100_ppm_drift_are_recovered_through_2_ms_of_jitter(seed):
    mapper = DeviceClockMapper()
    errors_ms = simulate(mapper, 1000, 30, offset_ns=1_700_000_000_123_456_789, drift=100e-6,
                         jitter_s=2e-3, seed=seed)
    settled = errors_ms[2000:]  # after the first two seconds of device time
    assert settled.max() <= 0.2
    assert mapper.drift_ppm == pytest.approx(100.0, abs=2.0)
    # Arrival time alone would have been off by up to the whole jitter.
    assert mapper.resets == 0


def test_sparse_load_cell_samples_at_80_hz_are_mapped_too():
    mapper = DeviceClockMapper(bucket_s=1.0)
    errors_ms = simulate(mapper, 80, 60, offset_ns=5_000_000_000, drift=-100e-6,
                         jitter_s=2e-3)
    assert errors_ms[400:].max() <= 0.2


def test_device_time_wraps_without_a_jump():
    mapper = DeviceClockMapper()
    errors_ms = simulate(mapper, 1000, 20, offset_ns=10**12, drift=50e-6, jitter_s=2e-3,
                         start_us=TIME_MODULO - 5_000_000)  # wraps five seconds in
    assert errors_ms[2000:].max() <= 0.2
    assert mapper.resets == 0


def test_a_rebooted_device_restarts_the_estimate():
    mapper = DeviceClockMapper()
    simulate(mapper, 1000, 5, offset_ns=10**12, drift=0.0, jitter_s=1e-3)
    # The device restarts: its clock is back near zero while host time went on.
    errors_ms = simulate(mapper, 1000, 5, offset_ns=10**12 + 5 * 10**9, drift=0.0,
                         jitter_s=1e-3, seed=3)
    assert mapper.resets == 1
    assert errors_ms[2000:].max() <= 0.2


def test_arrival_clock_subtracts_the_configured_latency():
    clock = ArrivalClock(latency_s=0.004)
    assert clock.source == 'arrival' and DeviceClockMapper.source == 'device'
    assert clock.stamp(1_000_000_000) == 996_000_000


@pytest.mark.parametrize('kwargs', [{'latency_s': -1.0}, {'latency_s': float('nan')},
                                    {'bucket_s': 0.0}, {'bucket_s': 30.0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ConfigError):
        DeviceClockMapper(**kwargs)


def test_out_of_range_device_times_are_refused():
    with pytest.raises(ConfigError, match='uint32'):
        DeviceClockMapper().stamp(0, TIME_MODULO)


def test_a_loaded_start_up_does_not_stamp_samples_in_the_future():
    # The first half-second's samples arrive fast, the next one's 0.1 s late (a machine busy
    # starting processes): a line through the two would say 20 % drift and stamp everything
    # after it far in the future. The drift is held to what a device clock can do, and no
    # stamp is after its sample's arrival.
    mapper = DeviceClockMapper()
    host = 1_700_000_000_000_000_000
    worst_ahead_ms = 0.0
    for i in range(800):  # 10 s at 80 samples/s
        device_us = i * 12_500
        true_ns = host + device_us * 1000
        late = 100_000_000 if 40 <= i < 80 else 1_000_000
        stamp = mapper.stamp(true_ns + late, device_us)
        worst_ahead_ms = max(worst_ahead_ms, (stamp - (true_ns + late)) / 1e6)
    assert worst_ahead_ms <= 0.0, worst_ahead_ms  # 280 ms without the bounds
    assert abs(mapper.drift_ppm) <= 6000.0


def test_a_stretch_of_late_samples_does_not_tilt_the_mapping_once_it_has_passed():
    # Three seconds in which every sample arrives 20-100 ms late (the whole suite starting on
    # two cores), then the usual 1-2 ms. A least-squares line through the bucket minima leans
    # on the late stretch for the whole 20 s window: it held the drift at its bound and
    # stamped samples up to 115 ms late on the fake rig. The lower envelope ignores the
    # stretch: two seconds after it, stamps are back on the floor.
    rng = np.random.default_rng(3)
    mapper = DeviceClockMapper()
    host = 1_700_000_000_000_000_000
    errors_ms = []
    for i in range(20_000):  # 20 s at 1 kHz
        true_ns = host + i * 1_000_000
        late_s = 0.001 + 0.001 * rng.random()
        if 1_000 <= i < 4_000:
            late_s += 0.02 + 0.08 * rng.random()
        stamp = mapper.stamp(true_ns + int(late_s * 1e9), 5_000 + i * 1_000)
        errors_ms.append(abs(stamp - true_ns) / 1e6)
    after = np.array(errors_ms[6_000:])
    assert after.max() <= 2.1, after.max()   # the 1-2 ms floor; 12 ms with the old fit
    assert abs(mapper.drift_ppm) <= 50.0, mapper.drift_ppm


def test_the_envelope_slope_is_the_line_under_the_points_not_through_them():
    # Points on a line of slope 1e-4 and, above it, a late cluster that would tilt a fit.
    on_line = [(t, 1e-4 * t) for t in np.linspace(0.0, 20.0, 21)]
    late = [(t, 1e-4 * t + 0.05) for t in np.linspace(2.0, 5.0, 7)]
    points = sorted(on_line + late)
    assert envelope_slope(points) == pytest.approx(1e-4, rel=1e-9)
    assert envelope_slope([(0.0, 0.0)]) == 0.0
    assert envelope_slope([(0.0, 0.0), (1.0, 0.002)]) == pytest.approx(0.002)


def test_a_step_back_inside_a_burst_is_never_taken_for_a_wrap():
    arrival = 10**12
    stamps = stamp_burst(DeviceClockMapper(), arrival, [1_000_000, 999_900], 12_500_000)
    assert all(arrival - 10**9 < s <= arrival for s in stamps), stamps  # was 4294.97 s early


def test_a_board_that_reboots_inside_one_read_is_not_stamped_an_hour_back():
    mapper = DeviceClockMapper(period_s=0.0125)
    arrival = 10**12
    for k in range(400):  # 5 s at 80 Hz
        mapper.stamp(arrival - 5 * 10**9 + k * 12_500_000, k * 12_500)
    stamps = stamp_burst(mapper, arrival, [5_000_000, 100], 12_500_000)
    assert all(arrival - 10**9 < s <= arrival for s in stamps), stamps  # was -4290 s


def stream(mapper, bad: dict[int, int], n=2400, period_us=12_500, jitter_s=0.001, seed=0):
    """Feed n samples at 80 Hz with device times replaced at ``bad``; return errors in ms."""
    rng = np.random.default_rng(seed)
    host = 10**12
    errors = []
    for k in range(n):
        taken = host + k * period_us * 1000
        arrival = taken + int(rng.uniform(0.0, jitter_s) * 1e9)
        device = bad.get(k, 5_000_000 + k * period_us)
        errors.append((mapper.stamp(arrival, device) - taken) / 1e6)
    return np.array(errors)


@pytest.mark.parametrize('jump_s', [0.5, 0.99, -0.2, -0.5, -0.99])
def test_one_bad_timestamp_moves_no_other_stamp(jump_s):
    # One sample 0.5 s ahead used to make every stamp 0.5 s early for the 20 s window (and the
    # node drop the next half second as out of order); a step back of 0.2-0.99 s the same.
    at = 800
    bad = {at: 5_000_000 + at * 12_500 + round(jump_s * 1e6)}
    errors = stream(DeviceClockMapper(period_s=0.0125), bad)
    others = np.delete(errors, at)
    assert np.abs(others[400:]).max() <= 12.5, np.abs(others[400:]).max()
    # The bad one is stamped by its place in the stream, or (a time exactly that of a sample
    # just sent: a replay, as far as times tell) as that sample was, for the drivers to drop.
    stamps = errors + np.arange(len(errors)) * 12.5
    assert abs(errors[at]) <= 12.5 or stamps[at] <= stamps[at - 1], errors[at]


def test_a_flipped_digit_on_an_ascii_line_moves_no_other_stamp():
    at = 1000
    true_us = 5_000_000 + at * 12_500
    digits = list(str(true_us))
    digits[1] = str((int(digits[1]) + 3) % 10)   # 17_500_000 -> 14_500_000 or so
    errors = stream(DeviceClockMapper(period_s=0.0125), {at: int(''.join(digits))})
    assert np.abs(errors[400:]).max() <= 12.5


def test_a_reset_restarts_the_estimate_and_is_counted():
    mapper = DeviceClockMapper(period_s=0.0125)
    stream(mapper, {}, n=400)
    mapper.reset()
    assert mapper.resets == 1 and mapper.last_raw is None
    assert mapper.stamp(10**12, 123) == 10**12  # the first sample after it: its arrival


def test_a_run_of_times_that_agree_is_believed_after_a_few_samples():
    # The board's clock really moved back 0.5 s and stays there (a restart that did not go
    # back near zero): after SUSPECT_RUN samples the estimate starts again from them.
    from softgrip_ros.devices.clock import SUSPECT_RUN
    bad = {k: 5_000_000 + k * 12_500 - 500_000 for k in range(1200, 2400)}
    mapper = DeviceClockMapper(period_s=0.0125)
    errors = stream(mapper, bad)
    assert mapper.resets == 1
    assert np.abs(errors[1200 + SUSPECT_RUN + 400:]).max() <= 12.5


def test_a_reboot_after_half_the_wrap_is_still_a_reboot():
    # After 35.8 minutes up, a reboot's step to near zero is shorter forward than back: it
    # must not pass for a leap ahead.
    mapper = DeviceClockMapper(period_s=0.0125)
    host, start_us = 10**12, 3_000_000_000
    for k in range(400):
        mapper.stamp(host + k * 12_500_000, start_us + k * 12_500)
    later = host + 400 * 12_500_000 + 2 * 10**9
    for k in range(3):
        mapper.stamp(later + k * 12_500_000, 1_000 + k * 12_500)
    assert mapper.resets == 1
