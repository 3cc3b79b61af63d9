"""The drivers' health decisions, without ROS: which fact wins, and what each one says."""

from __future__ import annotations

import pytest

from softgrip_ros.devices.health import (
    Level,
    OrderGuard,
    RateWindow,
    ReaderFacts,
    imu_health,
    load_cell_health,
)


def facts(reader_failure='', internal_error='', link_error=None, sample_age=0.01,
          stale_timeout=0.1) -> ReaderFacts:
    return ReaderFacts(reader_failure, internal_error, link_error, sample_age, stale_timeout)


def test_a_streaming_cell_and_imu_are_ok():
    assert load_cell_health(facts(), False, False) == (Level.OK, 'streaming')
    assert imu_health(facts(), False, 'calibrated') == (Level.OK, 'streaming')


@pytest.mark.parametrize('health', [
    lambda f: load_cell_health(f, True, True), lambda f: imu_health(f, True, 'failed: moved')])
def test_the_reader_outranks_everything_then_a_handling_error_then_the_link(health):
    everything = facts('the serial reader stopped: OSError()', 'KeyError: 3', 'EIO', None)
    assert health(everything) == (Level.ERROR, 'the serial reader stopped: OSError()')
    level, text = health(facts('', 'KeyError: 3', 'EIO', None))
    assert level is Level.ERROR and text.endswith('handling failed: KeyError: 3')
    assert health(facts('', '', 'EIO', None)) == (Level.ERROR, 'disconnected: EIO')


def test_a_frozen_cell_is_an_error_only_while_samples_still_come():
    level, text = load_cell_health(facts(sample_age=0.05), True, False)
    assert level is Level.ERROR and text.startswith('readings frozen')
    assert load_cell_health(facts(sample_age=0.5), True, False) == (
        Level.STALE, 'no recent samples')


def test_saturation_is_an_error_and_silence_is_stale():
    assert load_cell_health(facts(), False, True) == (
        Level.ERROR, 'saturated: the HX711 reads full scale')
    assert load_cell_health(facts(sample_age=None), False, False)[0] is Level.STALE


def test_the_imu_warns_on_frozen_readings_and_a_failed_calibration_but_stale_comes_first():
    assert imu_health(facts(sample_age=None), True, 'failed: x')[0] is Level.STALE
    assert imu_health(facts(), True, 'none') == (
        Level.WARN, 'readings frozen: the sensor repeats itself')
    assert imu_health(facts(), False, 'failed: the cube moved') == (
        Level.WARN, 'calibration failed: the cube moved')


def test_the_rate_is_taken_over_whole_windows():
    now = [0.0]
    window = RateWindow(1.0, clock=lambda: now[0])
    now[0] = 0.5
    assert window.update(40) == 0.0          # half a window: not yet
    now[0] = 1.0
    assert window.update(80) == pytest.approx(80.0)
    now[0] = 1.5
    assert window.update(200) == pytest.approx(80.0)   # kept until the next whole window
    now[0] = 2.0
    assert window.update(160) == pytest.approx(80.0)


def test_the_order_guard_drops_samples_at_or_before_the_last_one_out():
    guard = OrderGuard()
    assert [guard.accept(t) for t in (10, 20, 20, 15, 30)] == [True, True, False, False, True]
    assert guard.dropped == 2 and guard.last_ns == 30
