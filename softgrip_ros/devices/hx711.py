"""HX711 load-cell readings: counts to newtons, saturation, optional filters, tare and span.

Pure Python (no rclpy); the node in ``nodes/load_cell.py`` wires it to topics.

* The HX711 delivers 24-bit two's complement counts at 10 or 80 samples/s. Its output clips at
  0x7FFFFF and 0x800000 when the bridge signal is out of range (an overload, a broken wire):
  :func:`saturated` flags those codes, and a saturated count never becomes a force.
* :class:`ForceConverter`: ``force = sign * (counts - offset) / scale``, then optionally a median
  over the last ``median_window`` samples (against single-sample spikes; delay (window - 1) / 2
  samples) and a first-order low-pass at ``lowpass_cutoff`` Hz (scipy's Butterworth design;
  delay about 1 / (2 pi fc) at low frequencies). Both are off by default, so the force loop sees
  the cell's own dynamics.
* :class:`LoadCellDecoder` takes one channel's counts out of LOAD_CELL frames (or ASCII lines),
  stamped at sample time from the board's clock.
* :class:`SteadyCollector` gathers samples for tare (``offset`` = their mean with no load) and
  span (``scale`` = (mean - offset) / reference force), and refuses a window that is saturated
  or unsteady, saying why.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math

import numpy as np
from scipy import signal

from softgrip_ros.devices import protocol
from softgrip_ros.devices.clock import ArrivalClock, DeviceClockMapper, stamp_burst
from softgrip_ros.devices.protocol import LoadCellRaw
from softgrip_ros.errors import ConfigError

HX711_RATES = (10.0, 80.0)


def saturated(count: int) -> bool:
    """Return whether a count is one of the HX711's clipping codes."""
    return count >= LoadCellRaw.MAX_COUNT or count <= LoadCellRaw.MIN_COUNT


@dataclass(frozen=True)
class FilterSettings:
    """``median_window`` 0 (off) or an odd 3..15; ``lowpass_cutoff`` 0 (off) or Hz < rate / 2."""

    median_window: int = 0
    lowpass_cutoff: float = 0.0
    rate: float = 80.0

    def __post_init__(self) -> None:
        if self.rate not in HX711_RATES:
            raise ConfigError(f'an HX711 converts at 10 or 80 samples/s, got {self.rate!r}')
        if self.median_window != 0 and (self.median_window % 2 == 0
                                        or not 3 <= self.median_window <= 15):
            raise ConfigError('median_window must be 0 (off) or odd in 3..15, got '
                              f'{self.median_window!r}')
        if not (math.isfinite(self.lowpass_cutoff)
                and (self.lowpass_cutoff == 0.0 or 0.0 < self.lowpass_cutoff < self.rate / 2)):
            raise ConfigError(f'lowpass_cutoff must be 0 (off) or in (0, {self.rate / 2:g}) Hz '
                              f'(below Nyquist), got {self.lowpass_cutoff!r}')

    @property
    def delay(self) -> float:
        """Return the filters' delay at low frequencies (s)."""
        median = (self.median_window - 1) / 2.0 / self.rate if self.median_window else 0.0
        lowpass = 1.0 / (2.0 * math.pi * self.lowpass_cutoff) if self.lowpass_cutoff else 0.0
        return median + lowpass


class ForceConverter:
    """Counts to newtons through offset, scale and sign, then the optional filters."""

    def __init__(self, offset: float, scale: float, sign: float = 1.0,
                 filters: FilterSettings | None = None) -> None:
        if not (math.isfinite(offset) and math.isfinite(scale) and scale != 0.0):
            raise ConfigError(f'load cell offset must be finite and scale finite and non-zero, '
                              f'got offset {offset!r}, scale {scale!r}')
        if sign not in (1.0, -1.0):
            raise ConfigError(f'sign must be 1 or -1, got {sign!r}')
        self.offset, self.scale, self.sign = float(offset), float(scale), float(sign)
        self.filters = filters or FilterSettings()
        self._window: deque[float] = deque(maxlen=max(self.filters.median_window, 1))
        self._ba = None
        if self.filters.lowpass_cutoff:
            self._ba = signal.butter(1, self.filters.lowpass_cutoff, fs=self.filters.rate)
        self._state: np.ndarray | None = None

    def reset(self) -> None:
        """Forget filter history (after a gap in the stream)."""
        self._window.clear()
        self._state = None

    def newtons(self, count: int) -> float:
        """Return the force of one count, unfiltered."""
        return self.sign * (count - self.offset) / self.scale

    def __call__(self, count: int) -> float:
        """Return the filtered force of the next count (the caller has refused saturated ones)."""
        force = self.newtons(count)
        if self.filters.median_window:
            self._window.append(force)
            force = float(np.median(self._window))
        if self._ba is not None:
            b, a = self._ba
            if self._state is None:
                self._state = signal.lfilter_zi(b, a) * force  # start settled, not from zero
            out, self._state = signal.lfilter(b, a, [force], zi=self._state)
            force = float(out[0])
        return force


@dataclass
class SteadyCollector:
    """Collects ``samples`` counts and accepts them only if steady and unsaturated.

    Steady: the counts' standard deviation at most ``max_stddev`` (counts). The HX711's own
    noise is tens of counts; a hand on the rig or a motor still moving is hundreds.
    """

    samples: int = 80
    max_stddev: float = 200.0
    _counts: list[int] = field(default_factory=list)
    _saturated: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) \
                or not 5 <= self.samples <= 10_000:
            raise ConfigError(f'samples must be 5..10000, got {self.samples!r}')
        if not (math.isfinite(self.max_stddev) and self.max_stddev > 0.0):
            raise ConfigError(f'max_stddev must be > 0 counts, got {self.max_stddev!r}')

    @property
    def done(self) -> bool:
        """Return whether enough samples have been collected."""
        return len(self._counts) + self._saturated >= self.samples

    def add(self, count: int) -> bool:
        """Take one count; return whether collection is complete."""
        if not self.done:
            if saturated(count):
                self._saturated += 1
            else:
                self._counts.append(count)
        return self.done

    def mean(self) -> tuple[float | None, str]:
        """Return (mean count, '') or (None, why the window is refused)."""
        if self._saturated:
            return None, (f'saturated: {self._saturated} of {self.samples} samples at the '
                          "HX711's full-scale code; check the load and the wiring")
        if len(self._counts) < self.samples:
            return None, f'only {len(self._counts)} of {self.samples} samples'
        counts = np.array(self._counts, dtype=float)
        spread = float(counts.std())
        if spread > self.max_stddev:
            return None, (f'unsteady: stddev {spread:.0f} counts over {self.max_stddev:g}; keep '
                          'the load still')
        return float(counts.mean()), ''


def span_scale(mean: float, offset: float, reference_force: float, noise: float) -> float:
    """Return counts per newton from a steady mean under ``reference_force`` (N).

    Refuses a reference that barely moved the reading (not applied, or on the wrong cell).
    """
    if not (math.isfinite(reference_force) and reference_force != 0.0):
        raise ConfigError(f'reference_force must be a finite, non-zero force, got '
                          f'{reference_force!r}')
    moved = mean - offset
    if abs(moved) < max(10.0 * noise, 100.0):
        raise ConfigError(f'the reading moved only {moved:.0f} counts under {reference_force:g} '
                          'N: is the reference force applied, and the cell tared first?')
    return moved / reference_force


class LoadCellDecoder:
    """One channel of a load-cell board's frames, stamped (see the module docstring)."""

    def __init__(self, channel: int = 0, latency_s: float = 0.0,
                 device_timestamps: bool = True, rate: float = 80.0) -> None:
        if isinstance(channel, bool) or not 0 <= channel < LoadCellRaw.MAX_CHANNELS:
            raise ConfigError(f'channel must be 0..{LoadCellRaw.MAX_CHANNELS - 1}, got '
                              f'{channel!r}')
        self.channel = channel
        self.clock = (DeviceClockMapper(latency_s, period_s=1.0 / rate)
                      if device_timestamps else ArrivalClock(latency_s))
        self.stats = protocol.DecoderStats()
        self._period_ns = round(1e9 / rate)
        self._boot = protocol.BootWatch()

    def reset(self) -> None:
        """Start the device clock's estimate again (the link dropped)."""
        if isinstance(self.clock, DeviceClockMapper):
            self.clock.reset()

    def decode(self, frames: list[protocol.Frame], arrival_ns: int) -> list[tuple[int, int]]:
        """Return (stamp ns, count) for this channel in ``frames``."""
        out: list[tuple[int, int]] = []
        counts, times = [], []
        for frame in frames:
            message = frame.message
            if isinstance(message, LoadCellRaw):
                if self.channel >= len(message.counts):
                    self.stats.missing_channel += 1
                    continue
                counts.append(message.counts[self.channel])
                times.append(frame.device_time_us)
            else:
                self.stats.note(message)
                if self._boot.rebooted(message) and isinstance(self.clock, DeviceClockMapper):
                    # What came before the boot is stamped on the old clock, then it restarts.
                    out += zip(stamp_burst(self.clock, arrival_ns, times, self._period_ns),
                               counts)
                    counts, times = [], []
                    self.clock.reset()
        out += zip(stamp_burst(self.clock, arrival_ns, times, self._period_ns), counts)
        self.stats.samples += len(out)
        return out
