"""A load cell's samples from its board's frames to the topics, and its tare and span.

:class:`LoadCellPipeline` decodes each batch of frames (devices/hx711.LoadCellDecoder), drops a
sample stamped at or before the last one out, offers it to a tare or span under way, publishes
the raw counts, and publishes a force only for a count that is neither a clipping code nor part
of a frozen run (``frozen_samples`` identical counts in a row, which a noisy HX711 never
gives): a force loop fed by a cell in either state goes stale and zeroes its motor.

:class:`LoadCellCalibrationWorkflow` runs ``~/tare`` and ``~/calibrate_span``: collect a steady
window, compute the new offset or scale, adopt it, save it, publish it. Pure Python: no rclpy
here; the node passes its publishers and its logger in.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
import time
from typing import Any

from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import (
    LoadCellCalibration,
    load_load_cell_calibration,
    now_iso,
    save_calibration,
)
from softgrip_ros.devices.clock import epoch_offset_ns
from softgrip_ros.devices.frozen import FrozenDetector
from softgrip_ros.devices.handover import MAX_COLLECTION_WAIT, SampleHandover
from softgrip_ros.devices.health import OrderGuard
from softgrip_ros.devices.hx711 import (
    FilterSettings,
    ForceConverter,
    LoadCellDecoder,
    SteadyCollector,
    saturated,
    span_scale,
)
from softgrip_ros.errors import ConfigError

#: Diagnostics stay at ERROR for this long after the last saturated code (s).
SATURATION_HOLD = 2.0


class LoadCellPipeline:
    """Counts to published forces for one cell; see the module docstring.

    ``publish_raw(stamp_ns, count, count_less_offset, saturated)`` and
    ``publish_force(stamp_ns, newtons)`` are the node's publishers (stamps in ns since the
    epoch). ``log`` has ``warning`` and ``error`` with rclpy's ``throttle_duration_sec``.
    """

    def __init__(self, decoder: LoadCellDecoder, calibration: LoadCellCalibration,
                 sign: float, filters: FilterSettings, frozen_samples: int,
                 publish_raw: Callable[[int, int, float, bool], None],
                 publish_force: Callable[[int, float], None], log: Any) -> None:
        self.decoder = decoder
        self.sign = sign
        self.filters = filters
        self.calibration = calibration
        self.converter = self._converter()
        self.handover = SampleHandover()
        self.order = OrderGuard()
        self.frozen = FrozenDetector(frozen_samples)
        self._publish_raw = publish_raw
        self._publish_force = publish_force
        self._log = log
        self.published = 0
        self.saturated_samples = 0
        self.frozen_samples = 0
        self.last_saturated: float | None = None
        self.last_sample_monotonic: float | None = None

    def _converter(self) -> ForceConverter:
        return ForceConverter(self.calibration.offset, self.calibration.scale, self.sign,
                              self.filters)

    def adopt(self, calibration: LoadCellCalibration) -> None:
        """Convert with a new calibration from the next sample on (filters start again)."""
        self.calibration = calibration
        self.converter = self._converter()

    def reconnected(self) -> None:
        """Start again after the link came back: the filters and the frozen run."""
        self.converter.reset()
        self.frozen.reset()  # a replugged cell starts a new run of readings

    def saturated_within(self, now: float, hold: float = SATURATION_HOLD) -> bool:
        """Return whether a clipping code came within ``hold`` s before ``now``."""
        return self.last_saturated is not None and now - self.last_saturated < hold

    def handle(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        """Decode a batch of frames and publish what they bring."""
        # Stamps are monotonic (ordered, and deaf to wall-clock steps) until published.
        epoch_ns = epoch_offset_ns()
        for stamp_ns, count in self.decoder.decode(frames, arrival_ns):
            if not self.order.accept(stamp_ns):
                continue  # never a sample stamped before the one already published
            if self.handover.active:
                self.handover.offer(count)
            is_saturated = saturated(count)
            self._publish_raw(stamp_ns + epoch_ns, count, count - self.calibration.offset,
                              is_saturated)
            self.last_sample_monotonic = time.monotonic()
            # A clipping code repeats exactly: it is saturation (below), not a frozen cell.
            if not is_saturated and self.frozen.update(count):
                self.frozen_samples += 1
                self._log.error(f'load cell frozen: {self.frozen.repeats} identical counts in '
                                'a row; no force published', throttle_duration_sec=5.0)
                self.converter.reset()
                continue
            if is_saturated:
                # A clipping code is not a force: nothing goes out on ~/force, and the filters
                # start again after it.
                self.saturated_samples += 1
                self.last_saturated = self.last_sample_monotonic
                self._log.warning('load cell saturated: the HX711 reads full scale',
                                  throttle_duration_sec=5.0)
                self.converter.reset()
                continue
            self._publish_force(stamp_ns + epoch_ns, self.converter(count))
            self.published += 1


class LoadCellCalibrationWorkflow:
    """A cell's offset and scale: from parameters, its file, a tare or a span.

    ``state`` is what diagnostics show. ``on_adopted(calibration)`` publishes a calibration
    that came into use; ``log`` has ``info`` and ``error``.
    """

    def __init__(self, pipeline: LoadCellPipeline, path: str, port: str,
                 on_adopted: Callable[[LoadCellCalibration], None], log: Any) -> None:
        self.pipeline = pipeline
        self.path = path
        self.port = port
        self._on_adopted = on_adopted
        self._log = log
        self.state = 'from parameters'

    @staticmethod
    def from_file(path: str, fallback: LoadCellCalibration
                  ) -> tuple[LoadCellCalibration, str]:
        """Return the calibration to start with and its state: the file's if there is one.

        A bad file raises ConfigError (the node then stops with one line).
        """
        if not path:
            return fallback, 'from parameters'
        if not Path(path).expanduser().exists():
            return fallback, f'from parameters (no file at {path} yet)'
        return load_load_cell_calibration(path), f'loaded from {path}'

    def _collect(self, samples: int, rate: float, max_stddev: float,
                 alive: Callable[[], bool]) -> tuple[float | None, str]:
        # The reader thread feeds the collection; this waits for it, bounded.
        wait = samples / rate * 2.0 + 2.0
        if wait > MAX_COLLECTION_WAIT:
            return None, (f'{samples} samples at {rate:g} samples/s would take {wait:.0f} s; '
                          'ask for fewer')
        handover = self.pipeline.handover
        collection = handover.begin(SteadyCollector(samples, max_stddev))
        if not collection.wait(wait, alive):
            handover.cancel(collection)
            return None, f'no samples arrived in {wait:.0f} s'
        if collection.superseded:
            return None, 'superseded by a newer request'
        return collection.collector.mean()

    def _adopt(self, calibration: LoadCellCalibration, what: str) -> str:
        self.pipeline.adopt(calibration)
        self.state = what
        note = ''
        if self.path:
            try:
                save_calibration(calibration, self.path)
                note = f', saved to {self.path}'
            except ConfigError as exc:
                note = f', not saved: {exc}'
                self._log.error(str(exc))
        self._on_adopted(calibration)
        return note

    def tare(self, samples: int, rate: float, max_stddev: float,
             alive: Callable[[], bool]) -> tuple[bool, str]:
        """Take the steady mean of ``samples`` as the no-load offset; return (success, message)."""
        mean, why = self._collect(samples, rate, max_stddev, alive)
        if mean is None:
            return False, f'tare refused: {why}'
        old = self.pipeline.calibration
        note = self._adopt(LoadCellCalibration(mean, old.scale, now_iso(), old.spanned,
                                               old.reference_force, self.port), 'tared')
        message = f'offset {mean:.0f} counts{note}'
        self._log.info(f'tared: {message}')
        return True, message

    def span(self, samples: int, rate: float, max_stddev: float, reference: float,
             alive: Callable[[], bool]) -> tuple[bool, str]:
        """Scale from the steady mean under ``reference`` N; return (success, message)."""
        mean, why = self._collect(samples, rate, max_stddev, alive)
        if mean is None:
            return False, f'span refused: {why}'
        old = self.pipeline.calibration
        try:
            scale = span_scale(mean, old.offset, reference * self.pipeline.sign,
                               max_stddev / 10.0)
        except ConfigError as exc:
            return False, f'span refused: {exc}'
        note = self._adopt(LoadCellCalibration(old.offset, scale, old.tared, now_iso(),
                                               reference, self.port), 'spanned')
        message = f'scale {scale:.2f} counts/N from {reference:g} N{note}'
        self._log.info(f'span: {message}')
        return True, message


def settings_problem(values: dict[str, Any]) -> str | None:
    """Return what is wrong with a load cell's parameters taken together, or None.

    Their ranges are checked where they are declared; this is what a range cannot say.
    """
    if values['rate'] not in (10.0, 80.0):
        return ('parameter rate must be 10 or 80 (what an HX711 converts at), got '
                f'{values["rate"]:g}')
    if values['sign'] == 0:
        return 'parameter sign must be 1 or -1, got 0'
    if values['channel'] >= values['channels'] and values['protocol'] == 'ascii':
        return (f'parameter channel {values["channel"]} is past the {values["channels"]} '
                'counts per line (channels)')
    if values['scale'] == 0.0:
        return 'parameter scale must not be zero'
    return None
