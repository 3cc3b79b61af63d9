"""Stamping samples when they were taken: device time mapped to host time, or arrival time.

USB adds a few milliseconds of latency to every sample, never less than some floor and with
jitter on top, so the arrival time is late by a varying amount. The device's own timestamp
(microseconds since boot, uint32) is exact but on another clock that drifts by tens of ppm.
:class:`DeviceClockMapper` estimates the map host = device + offset + drift * device online,
from the lower envelope of (arrival - device time): the samples that arrived fastest. Minima
per bucket of device time are fitted with the lower envelope (the lower convex hull) over a
sliding window, which recovers offset and drift and ignores the jitter above the floor and any
stretch of uniformly late samples. A configured latency (the floor itself, which no timestamp
can reveal) is subtracted last.

Without device timestamps, :class:`ArrivalClock` stamps arrival time minus the configured
latency; ``source`` tells diagnostics which of the two is in use.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
import math

import numpy as np

from softgrip_ros.errors import ConfigError

TIME_MODULO = 1 << 32  # device time wraps here (about 71.6 minutes of microseconds)
#: A microcontroller's clock is off by less than this: a crystal by 20-100 ppm, the ceramic
#: resonator of an Arduino Uno or Pro Mini by up to about 0.5 %. A fitted drift beyond it is
#: host jitter (a loaded machine at start-up), not the device's clock: a line through two
#: points 0.5 s apart, one of them 0.1 s late, says 20 %. An RC oscillator (the MPU6050's
#: sample clock) may need a wider bound: ``max_drift``.
MAX_DRIFT = 6.0e-3
#: Below this span of device time the envelope is too short to fit a drift to at all.
MIN_DRIFT_SPAN_S = 0.3


class ArrivalClock:
    """Stamps a sample with its arrival time minus a configured latency."""

    source = 'arrival'

    def __init__(self, latency_s: float = 0.0) -> None:
        if not (math.isfinite(latency_s) and 0.0 <= latency_s < 1.0):
            raise ConfigError(f'latency must be in [0, 1) s, got {latency_s!r}')
        self._latency_ns = round(latency_s * 1e9)

    def stamp(self, arrival_ns: int, device_time_us: int | None = None) -> int:
        """Return the sample's stamp in host nanoseconds."""
        return arrival_ns - self._latency_ns


class DeviceClockMapper:
    """Maps wrapping device microseconds to host nanoseconds, with online offset and drift.

    ``bucket_s`` is the span of device time whose fastest sample makes one envelope point;
    ``window_s`` the span of envelope points in the fit. A device time that jumps backwards by
    more than ``reset_jump_s`` (a rebooted device), or forwards by that much more than host time
    has advanced, restarts the estimate; ``resets`` counts those. The fitted drift is held
    within ``max_drift``, and fitted at all only over at least MIN_DRIFT_SPAN_S of device time.
    """

    source = 'device'

    def __init__(self, latency_s: float = 0.0, bucket_s: float = 0.5, window_s: float = 20.0,
                 reset_jump_s: float = 1.0, max_drift: float = MAX_DRIFT) -> None:
        if not (math.isfinite(latency_s) and 0.0 <= latency_s < 1.0):
            raise ConfigError(f'latency must be in [0, 1) s, got {latency_s!r}')
        if not (0.0 < bucket_s < window_s):
            raise ConfigError(f'need 0 < bucket_s < window_s, got {bucket_s}, {window_s}')
        self._latency_ns = round(latency_s * 1e9)
        self._bucket_us = round(bucket_s * 1e6)
        self._max_points = max(2, math.ceil(window_s / bucket_s))
        self._reset_jump_us = round(reset_jump_s * 1e6)
        self._max_drift = max_drift
        self.resets = 0
        self._restart()

    def _restart(self) -> None:
        self._last_raw: int | None = None
        self._wraps = 0
        self._last_arrival_ns = 0
        self._origin_us = 0   # device time of the first sample: keeps the fit's numbers small
        self._origin_ns = 0
        self._points: deque[tuple[float, float]] = deque(maxlen=self._max_points)
        self._bucket_index: int | None = None
        self._bucket_best: tuple[float, float] | None = None
        self._offset_s = 0.0  # host - device at the origin, seconds (after the origin's own)
        self._drift = 0.0     # d(host - device) / d(device), dimensionless

    @property
    def latency_ns(self) -> int:
        """Return the configured latency floor (ns) subtracted from every stamp."""
        return self._latency_ns

    @property
    def drift_ppm(self) -> float:
        """Return the estimated drift of the host clock against the device's, in ppm."""
        return self._drift * 1e6

    @property
    def offset_ns(self) -> int:
        """Return the estimated host - device offset at the first sample, nanoseconds."""
        return self._origin_ns - self._origin_us * 1000 + round(self._offset_s * 1e9)

    def _unwrap(self, raw: int, arrival_ns: int) -> int | None:
        if self._last_raw is None:
            return raw
        step = (raw - self._last_raw) % TIME_MODULO
        if step >= TIME_MODULO // 2:
            step -= TIME_MODULO  # behind the last sample
        host_step_us = (arrival_ns - self._last_arrival_ns) / 1000.0
        if step < -self._reset_jump_us or step > host_step_us + self._reset_jump_us:
            return None
        if raw < self._last_raw and step > 0:
            self._wraps += 1
        elif raw > self._last_raw and step < 0:
            self._wraps -= 1  # a late sample from before the last wrap
        return self._wraps * TIME_MODULO + raw

    def stamp(self, arrival_ns: int, device_time_us: int) -> int:
        """Feed one sample; return its stamp (host nanoseconds at which it was taken)."""
        if not 0 <= device_time_us < TIME_MODULO:
            raise ConfigError(f'device time must be a uint32, got {device_time_us!r}')
        device_us = self._unwrap(device_time_us, arrival_ns)
        if device_us is None:
            self.resets += 1
            self._restart()
            device_us = device_time_us
        if self._last_raw is None:
            self._origin_us = device_us
            self._origin_ns = arrival_ns
        self._last_raw = device_time_us
        self._last_arrival_ns = arrival_ns
        self._observe(device_us, arrival_ns)
        # No sample was taken after it arrived: a fit extrapolated past its points (a drift
        # estimate still settling) is held to that.
        return min(self._map(device_us), arrival_ns - self._latency_ns)

    def _observe(self, device_us: int, arrival_ns: int) -> None:
        t = (device_us - self._origin_us) * 1e-6
        delay = (arrival_ns - self._origin_ns) * 1e-9 - t  # host - device, relative to origin
        index = (device_us - self._origin_us) // self._bucket_us
        if index != self._bucket_index:
            if self._bucket_best is not None:
                self._points.append(self._bucket_best)
                self._fit()
            self._bucket_index = index
            self._bucket_best = (t, delay)
        elif delay < self._bucket_best[1]:
            self._bucket_best = (t, delay)
        if len(self._points) < 2:
            # Too early for a line: the fastest sample so far is the best offset there is.
            best = min([p[1] for p in self._points] + [self._bucket_best[1]])
            self._offset_s, self._drift = best, 0.0

    def _fit(self) -> None:
        if len(self._points) < 2:
            return
        t, delay = np.array(self._points).T
        slope = 0.0
        if np.ptp(t) >= MIN_DRIFT_SPAN_S:
            # Sorted: a device time that stepped back a little (allowed short of a reset)
            # can append a point older than the last.
            slope = min(max(envelope_slope(sorted(self._points)), -self._max_drift),
                        self._max_drift)
        # Lower the line onto the fastest points, so the floor is what is mapped and no sample
        # the fit has seen is stamped after it arrived.
        intercept = float(np.min(delay - slope * t))
        self._drift, self._offset_s = slope, intercept

    def _map(self, device_us: int) -> int:
        t = (device_us - self._origin_us) * 1e-6
        host_s = t + self._offset_s + self._drift * t
        return self._origin_ns + round(host_s * 1e9) - self._latency_ns


def envelope_slope(points: Sequence[tuple[float, float]]) -> float:
    """Return the slope of the lower envelope of (time, delay) points, sorted by time.

    The envelope is the lower convex hull; its line is the hull edge over the points' mean
    time, which of all lines below every point is the one closest to them on average (the
    linear programme of clock synchronisation). Unlike a least-squares line through the
    bucket minima, it is not tilted by a stretch in which every sample came late (a loaded
    start-up): late buckets lie above the envelope and do not touch it. A line through two
    points is exact; for the hull itself, a monotone chain over a few dozen points is shorter
    than handling Qhull's refusal of collinear input.
    """
    hull: list[tuple[float, float]] = []
    for point in points:
        while len(hull) >= 2 and _turn(hull[-2], hull[-1], point) <= 0.0:
            hull.pop()
        hull.append(point)
    if len(hull) < 2:
        return 0.0
    mean_t = sum(p[0] for p in points) / len(points)
    # The hull ends at the latest point, at or after the mean: some edge spans the mean.
    (t0, d0), (t1, d1) = next((a, b) for a, b in zip(hull, hull[1:]) if b[0] >= mean_t)
    return (d1 - d0) / (t1 - t0) if t1 > t0 else 0.0


def _turn(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    """Return the cross product (b - a) x (c - a): positive for a left (counter-clockwise) turn."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def stamp_burst(clock: DeviceClockMapper | ArrivalClock, arrival_ns: int,
                device_times_us: list[int | None], period_ns: int) -> list[int]:
    """Return host stamps for samples that arrived together, oldest first.

    With device times, every sample is fed to the mapper, and since the mapping after the whole
    burst is the best one, the earlier samples are then restamped from the newest by their
    device-time differences (at the estimated drift). Without them (or with an ArrivalClock)
    the newest is stamped on arrival and the earlier ones back-dated by the nominal
    ``period_ns``: the burst came out of the device's buffer, one sample per period.
    """
    n = len(device_times_us)
    if not isinstance(clock, DeviceClockMapper) or any(t is None for t in device_times_us):
        newest = (clock.stamp(arrival_ns) if isinstance(clock, ArrivalClock)
                  else arrival_ns - clock.latency_ns)
        return [newest - (n - 1 - i) * period_ns for i in range(n)]
    stamps = [clock.stamp(arrival_ns, t) for t in device_times_us]
    if n > 1:
        newest, newest_us = stamps[-1], device_times_us[-1]
        scale = 1000.0 * (1.0 + clock.drift_ppm * 1e-6)
        stamps = [newest - round(((newest_us - t) % TIME_MODULO) * scale)
                  for t in device_times_us]
    return stamps
