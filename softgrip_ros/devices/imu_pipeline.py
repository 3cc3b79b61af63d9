"""The IMU's samples from the chip to the topics, and its calibration workflow.

:class:`ImuPipeline` takes each read's stamped samples (devices/mpu6050.py) and, per sample:
offers it to a calibration under way, watches for frozen readings, subtracts the calibration,
drops one stamped at or before the last one out, steps the orientation filter by the time
since the previous sample (not across a gap), and hands the result to the node's publisher,
with the die temperature at its own lower rate. A read's burst is paced out as it was
sampled (:data:`PACE_LIMIT`).

:class:`ImuCalibrationWorkflow` runs ``~/calibrate``: collect, check that the cube was still,
adopt, save, and say what happened in a state string that diagnostics show. Pure Python: no
rclpy here; the node passes its publishers and its logger in.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
import time
from typing import Any

from softgrip_ros.devices.calibration import (
    ImuCalibration,
    StillCalibrator,
    load_calibration,
    save_calibration,
)
from softgrip_ros.devices.clock import epoch_offset_ns
from softgrip_ros.devices.frozen import FrozenDetector
from softgrip_ros.devices.handover import MAX_COLLECTION_WAIT, SampleHandover
from softgrip_ros.devices.health import OrderGuard
from softgrip_ros.devices.mpu6050 import StampedSample
from softgrip_ros.devices.orientation_estimator import OrientationFilter
from softgrip_ros.errors import ConfigError

#: Identical consecutive readings that mark a frozen sensor: real data always carries noise.
FROZEN_AFTER = 50
#: s a sample of a burst may be held back to publish the burst at its sampling pace.
PACE_LIMIT = 0.006

Vector = Sequence[float]
#: publish(stamp_ns, accel, gyro, orientation): stamps in ns since the epoch.
Publish = Callable[[int, Vector, Vector, Any], None]


class ImuPipeline:
    """Calibrated, ordered, filtered samples out of each read; see the module docstring."""

    def __init__(self, orientation: OrientationFilter, publish: Publish,
                 publish_temperature: Callable[[int, float], None],
                 temperature_period_ns: int) -> None:
        self.filter = orientation
        self._publish = publish
        self._publish_temperature = publish_temperature
        self._temperature_period_ns = temperature_period_ns
        self._next_temperature_ns = 0
        # Swapped whole by a calibration (another thread): read once per burst.
        self.calibration = ImuCalibration()
        self._filter_reset_due = False
        self.handover = SampleHandover()
        self.frozen = FrozenDetector(FROZEN_AFTER)
        self.order = OrderGuard()
        self._last_stamp_ns: int | None = None   # the filter's previous step; None after a gap
        self.published = 0
        self.last_sample_monotonic: float | None = None

    def adopt(self, calibration: ImuCalibration) -> None:
        """Use a new calibration from the next burst on (the filter starts again with it)."""
        self.calibration = calibration
        self._filter_reset_due = True

    def gap(self) -> None:
        """Say that the next samples do not follow on: the filter is not stepped across."""
        self._last_stamp_ns = None

    def handle(self, samples: list[StampedSample]) -> None:
        """Publish one read's samples (monotonic stamps), paced as they were sampled."""
        if self._filter_reset_due:
            self._filter_reset_due = False
            self.filter.reset()  # its bias estimate was learnt against the old calibration
        calibration = self.calibration
        gb, ao = calibration.gyro_bias, calibration.accel_offset
        handover, orientation, order = self.handover, self.filter, self.order
        # A read brings a burst (a board sends on its USB poll, a FIFO is read in blocks):
        # published at once, its samples reach a default sensor-data subscriber (depth 5)
        # faster than it takes them, as `ros2 topic hz` shows. Each is published as far
        # after the first as it was sampled after it, unless that is more than PACE_LIMIT
        # after the read (a driver catching up publishes at once).
        first_ns, read_at = samples[0][0], time.monotonic()
        # Stamps are monotonic (ordered, and deaf to wall-clock steps) until published.
        epoch_ns = epoch_offset_ns()
        for stamp_ns, sample in samples:
            due = read_at + (stamp_ns - first_ns) * 1e-9
            wait = due - time.monotonic()
            if 0.0 < wait and due - read_at <= PACE_LIMIT:
                time.sleep(wait)
            accel, gyro = sample.accel, sample.gyro
            if handover.active:
                handover.offer(gyro, accel)
            self.frozen.update((accel, gyro))
            accel = (accel[0] - ao[0], accel[1] - ao[1], accel[2] - ao[2])
            gyro = (gyro[0] - gb[0], gyro[1] - gb[1], gyro[2] - gb[2])
            if not order.accept(stamp_ns):
                continue  # never publish a sample stamped before the previous one
            last = self._last_stamp_ns
            orientation.update(gyro, accel, 0.0 if last is None else (stamp_ns - last) * 1e-9)
            self._last_stamp_ns = stamp_ns
            self._publish(stamp_ns + epoch_ns, accel, gyro, orientation.orientation())
            if stamp_ns >= self._next_temperature_ns:
                self._next_temperature_ns = stamp_ns + self._temperature_period_ns
                self._publish_temperature(stamp_ns + epoch_ns, sample.temperature)
            self.published += 1
        self.last_sample_monotonic = time.monotonic()


class ImuCalibrationWorkflow:
    """The IMU's calibration: loaded from its file, or collected, checked, adopted and saved.

    ``state`` is what diagnostics show: ``none``, ``loaded from <file>``, ``calibrating``,
    ``calibrated`` (``, saved to <file>`` or ``, not saved: <why>``), or ``failed: <why>``.
    ``on_adopted(calibration)`` publishes a calibration that came into use. ``log`` has
    ``info``, ``warning`` and ``error`` (the node's rclpy logger).
    """

    def __init__(self, pipeline: ImuPipeline, path: str, device: str,
                 on_adopted: Callable[[ImuCalibration], None], log: Any) -> None:
        self.pipeline = pipeline
        self.path = path
        self.device = device
        self._on_adopted = on_adopted
        self._log = log
        self.state = 'none'

    def load(self) -> None:
        """Load the file if there is one (a bad file raises ConfigError); publish the one used."""
        path = self.path
        if path and not Path(path).expanduser().exists():
            self._log.info(f'no calibration at {path} yet: call ~/calibrate to make one')
        elif path:
            self.pipeline.calibration = load_calibration(path)
            self.state = f'loaded from {path}'
            self._log.info(f'calibration loaded from {path}: gyro bias '
                           f'{[round(v, 5) for v in self.pipeline.calibration.gyro_bias]} rad/s')
        self._on_adopted(self.pipeline.calibration)

    def calibrate(self, samples: int, max_gyro_stddev: float, accel_mode: str, rate: float,
                  alive: Callable[[], bool]) -> tuple[bool, str]:
        """Collect ``samples`` at ``rate``, check and adopt them; return (success, message).

        Blocks until the reader thread has handed over enough samples, bounded by twice their
        time plus 2 s, and gives up as soon as ``alive()`` is false.
        """
        wait = samples / rate * 2.0 + 2.0
        if wait > MAX_COLLECTION_WAIT:
            return False, (f'{samples} samples at {rate:g} Hz would take {wait:.0f} s; lower '
                           'calibration_samples')
        handover = self.pipeline.handover
        collection = handover.begin(StillCalibrator(
            samples=samples, max_gyro_stddev=max_gyro_stddev, accel_mode=accel_mode,
            device=self.device))
        previous_state, self.state = self.state, 'calibrating'
        if previous_state == 'calibrating':
            previous_state = 'none'
        if not collection.wait(wait, alive):
            handover.cancel(collection)
            if not handover.active:
                self.state = previous_state
            return False, f'no samples arrived in {wait:.0f} s' if alive() else 'shutting down'
        if collection.superseded:
            return False, 'superseded by a newer calibration request'
        result = collection.collector.result()
        if result.calibration is None:
            self.state = f'failed: {result.message}'
            self._log.warning(f'calibration failed: {result.message}')
            return False, result.message
        self.pipeline.adopt(result.calibration)
        self.state = 'calibrated'
        if self.path:
            try:
                save_calibration(result.calibration, self.path)
                self.state = f'calibrated, saved to {self.path}'
            except ConfigError as exc:
                self.state = f'calibrated, not saved: {exc}'
                self._log.error(str(exc))
        self._log.info(f'calibrated: {result.message}')
        self._on_adopted(result.calibration)
        return True, result.message
