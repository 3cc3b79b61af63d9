"""The IMU's sample pipeline and calibration workflow, without ROS."""

from __future__ import annotations

import threading

import pytest

from softgrip_ros.devices.calibration import ImuCalibration, load_calibration
from softgrip_ros.devices.imu_pipeline import ImuCalibrationWorkflow, ImuPipeline
from softgrip_ros.devices.mpu6050 import ImuSample, StampedSample
from softgrip_ros.devices.orientation_estimator import FilterGains, OrientationFilter

from support.logs import Log

G = 9.80665



def pipeline(temperature_period_ns: int = 10_000_000):
    out, temperatures = [], []
    p = ImuPipeline(OrientationFilter(FilterGains()),
                    lambda stamp, accel, gyro, q: out.append((stamp, accel, gyro, q)),
                    lambda stamp, t: temperatures.append((stamp, t)), temperature_period_ns)
    return p, out, temperatures


def samples(start_ns: int, count: int, gyro=(0.01, 0.0, 0.0), period_ns: int = 1_000_000):
    return [StampedSample(start_ns + i * period_ns, ImuSample((0.0, 0.0, G), gyro, 30.0 + i))
            for i in range(count)]


def test_the_calibration_is_subtracted_and_stamps_carry_the_epoch():
    p, out, _ = pipeline()
    p.calibration = ImuCalibration(gyro_bias=(0.01, 0.0, 0.0), accel_offset=(0.0, 0.0, 0.5))
    p.handle(samples(1_000_000_000, 3))
    assert len(out) == 3 and p.published == 3
    stamp, accel, gyro, _ = out[0]
    assert gyro == pytest.approx((0.0, 0.0, 0.0)) and accel[2] == pytest.approx(G - 0.5)
    assert stamp > 1_000_000_000_000_000   # monotonic stamps go out as times since the epoch


def test_a_sample_stamped_at_or_before_the_last_one_out_is_dropped():
    p, out, _ = pipeline()
    p.handle(samples(2_000_000, 3))
    p.handle(samples(1_000_000, 3))          # all behind the last one out
    assert len(out) == 3 and p.order.dropped == 3


def test_the_temperature_goes_out_at_its_own_lower_rate():
    p, out, temperatures = pipeline(temperature_period_ns=5_000_000)
    p.handle(samples(0, 20))
    assert len(out) == 20 and [t for _, t in temperatures] == [30.0, 35.0, 40.0, 45.0]


def test_the_filter_is_not_stepped_across_a_gap():
    p, out, _ = pipeline()
    steps = []
    real_update = p.filter.update
    p.filter.update = lambda gyro, accel, dt: (steps.append(dt), real_update(gyro, accel, dt))
    p.handle(samples(0, 2))
    p.gap()
    p.handle(samples(500_000_000, 2))
    assert steps == pytest.approx([0.0, 0.001, 0.0, 0.001])


def test_a_new_calibration_restarts_the_filter_at_the_next_burst():
    p, _, _ = pipeline()
    p.handle(samples(0, 5))
    resets = []
    p.filter.reset = lambda: resets.append(1)
    p.adopt(ImuCalibration(gyro_bias=(0.001, 0.0, 0.0)))
    p.handle(samples(10_000_000, 2))
    p.handle(samples(20_000_000, 2))
    assert resets == [1]


def feed(p: ImuPipeline, stop: threading.Event, gyro=(0.02, -0.01, 0.005)) -> None:
    start = 0
    while not stop.is_set():
        p.handle(samples(start, 10, gyro=gyro))
        start += 10_000_000
        stop.wait(0.001)


def test_a_still_calibration_is_adopted_saved_and_published(tmp_path):
    p, _, _ = pipeline()
    published, log = [], Log()
    path = str(tmp_path / 'imu.yaml')
    workflow = ImuCalibrationWorkflow(p, path, 'sim', published.append, log)
    stop = threading.Event()
    thread = threading.Thread(target=feed, args=(p, stop))
    thread.start()
    try:
        ok, message = workflow.calibrate(200, 0.005, 'none', 1000.0, lambda: True)
    finally:
        stop.set()
        thread.join()
    assert ok, message
    assert p.calibration.gyro_bias == pytest.approx((0.02, -0.01, 0.005))
    assert workflow.state == f'calibrated, saved to {path}'
    assert load_calibration(path).gyro_bias == pytest.approx((0.02, -0.01, 0.005))
    assert published == [p.calibration] and ('info', f'calibrated: {message}') in log.lines


def test_a_calibration_with_no_samples_gives_up_and_keeps_the_state():
    p, _, _ = pipeline()
    workflow = ImuCalibrationWorkflow(p, '', 'sim', lambda c: None, Log())
    alive = iter([True, True, False, False])
    ok, message = workflow.calibrate(10, 0.005, 'none', 1000.0, lambda: next(alive, False))
    assert (ok, message, workflow.state) == (False, 'shutting down', 'none')


def test_a_collection_too_long_to_wait_for_is_refused():
    p, _, _ = pipeline()
    workflow = ImuCalibrationWorkflow(p, '', 'sim', lambda c: None, Log())
    ok, message = workflow.calibrate(50000, 0.005, 'none', 100.0, lambda: True)
    assert not ok and 'lower calibration_samples' in message


def test_loading_says_when_there_is_no_file_yet_and_publishes_what_is_in_use(tmp_path):
    p, _, _ = pipeline()
    published, log = [], Log()
    ImuCalibrationWorkflow(p, str(tmp_path / 'none.yaml'), 'sim', published.append, log).load()
    assert published == [ImuCalibration()] and log.lines[0][1].startswith('no calibration at')
