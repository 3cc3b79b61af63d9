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

Arrival times are on the monotonic clock (what the readers take them from), so that a step of
the wall clock (NTP, a user setting the date) moves no envelope and drops no sample. Stamps
become ROS time only as they are published, with :func:`epoch_offset_ns`: a wall-clock step
then moves the published epoch, and nothing else.
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Sequence
import math
import time

import numpy as np

# Device time wraps at TIME_MODULO (about 71.6 minutes of microseconds).
from softgrip_ros.devices.protocol import BOOT_WINDOW_US, TIME_MODULO
from softgrip_ros.errors import ConfigError

#: A microcontroller's clock is off by less than this: a crystal by 20-100 ppm, the ceramic
#: resonator of an Arduino Uno or Pro Mini by up to about 0.5 %. A fitted drift beyond it is
#: host jitter (a loaded machine at start-up), not the device's clock: a line through two
#: points 0.5 s apart, one of them 0.1 s late, says 20 %. An RC oscillator (the MPU6050's
#: sample clock) may need a wider bound: ``max_drift``.
MAX_DRIFT = 6.0e-3
#: Below this span of device time the envelope is too short to fit a drift to at all.
MIN_DRIFT_SPAN_S = 0.3
#: How many suspect samples in a row, agreeing with each other, are believed; of samples back
#: near zero (a reboot, unless a corrupt timestamp happens to land there), fewer.
SUSPECT_RUN = 5
BOOT_RUN = 3
#: Agreeing: arrival minus device time within this across the run, plus a period per sample
#: (a burst's samples arrive together); a corrupt timestamp is off by its own random amount.
SUSPECT_SPREAD_S = 0.02
#: How far below the envelope a sample may fall without a period to judge by, and at most.
DEFAULT_LEAD_S = 2e-3
MIN_LEAD_S = 2e-4
#: How wrong a fitted drift can still be (a crystal's drift from a few seconds of envelope).
DRIFT_SLACK = 2e-4
#: Device times remembered, to tell a replayed sample (one sent again at once: a link that
#: repeats what it had just sent) from a corrupt or stepped-back one.
RECENT_TIMES = 16
#: Steps between believed samples whose median is the period the device keeps.
PERIOD_STEPS = 15
#: An envelope point is the bucket's this-fastest sample, not its fastest.
BUCKET_RANK = 4
#: How many samples back a burst's run may link (a long burst: a host's stall at 1 kHz).
RUN_LOOKBACK = 64


def epoch_offset_ns() -> int:
    """Return wall-clock minus monotonic time now, ns: a monotonic stamp plus it is ROS time."""
    return time.time_ns() - time.monotonic_ns()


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

    ``bucket_s`` is the span of device time whose ``bucket_rank``-th fastest sample makes one
    envelope point (not the fastest: a time that slipped past the judgement below could set
    the floor for the whole window; 1 for times that cannot be corrupt, a chip's count);
    ``window_s`` the span of envelope points in the fit. The fitted drift is held within
    ``max_drift``, and fitted at all only over at least MIN_DRIFT_SPAN_S of device time.

    Every sample is judged before the envelope sees it, so that one bad timestamp (a flipped
    bit in an ASCII digit, a corrupt frame that passed its CRC) cannot move every later stamp:

    - the exact device time of a recent sample: a replay, stamped as that sample was;
    - a step back, or (once the first bucket has closed) a device time that says the sample
      was taken after it arrived (below the envelope by more than the lead tolerance, half a
      period): a suspect. It is stamped one ``period_s`` after the previous stamp (on arrival
      when no period is given), and the envelope never sees it.
    - Suspects in a row that agree with each other are believed: BOOT_RUN of them back near
      zero (under BOOT_WINDOW_US) are a rebooted board, and SUSPECT_RUN stepped back are a
      clock that moved: the estimate restarts from them (``resets`` counts restarts;
      :meth:`reset` is one on a reconnection). SUSPECT_RUN ahead are a floor lower than the
      envelope had seen (the fit takes them), or beyond ``reset_jump_s``, a clock that moved.

    ``suspects`` counts the samples stamped by sequence instead of by their device time.
    """

    source = 'device'

    def __init__(self, latency_s: float = 0.0, bucket_s: float = 0.5, window_s: float = 20.0,
                 reset_jump_s: float = 1.0, max_drift: float = MAX_DRIFT,
                 period_s: float | None = None, bucket_rank: int = BUCKET_RANK) -> None:
        if not (math.isfinite(latency_s) and 0.0 <= latency_s < 1.0):
            raise ConfigError(f'latency must be in [0, 1) s, got {latency_s!r}')
        if not (0.0 < bucket_s < window_s):
            raise ConfigError(f'need 0 < bucket_s < window_s, got {bucket_s}, {window_s}')
        if period_s is not None and not (math.isfinite(period_s) and 0.0 < period_s < 1.0):
            raise ConfigError(f'period must be in (0, 1) s, got {period_s!r}')
        self._latency_ns = round(latency_s * 1e9)
        self._bucket_us = round(bucket_s * 1e6)
        self._max_points = max(2, math.ceil(window_s / bucket_s))
        self._reset_jump_us = round(reset_jump_s * 1e6)
        self._max_drift = max_drift
        if not 1 <= bucket_rank <= 16:
            raise ConfigError(f'bucket_rank must be 1..16, got {bucket_rank!r}')
        self._nominal_ns = None if period_s is None else round(period_s * 1e9)
        self._rank = bucket_rank
        self.resets = 0
        self.suspects = 0
        self.last_device_us: int | None = None  # the last believed sample's unwrapped time
        self.took_back = False   # whether the last sample showed the one before it was bad
        self.last_kind = 'believed'   # what the last sample was: believed, suspect or replay
        self._restart()

    def reset(self) -> None:
        """Restart the estimate: the link reconnected, or the board said it booted."""
        self.resets += 1
        self._restart()

    def _restart(self) -> None:
        self._last_raw: int | None = None
        self._last_device_us = 0    # unwrapped time of the last believed sample
        self._last_stamp_ns: int | None = None
        self._origin_us = 0   # device time of the first sample: keeps the fit's numbers small
        self._origin_ns = 0
        self._points: deque[tuple[float, float]] = deque(maxlen=self._max_points)
        self._bucket_index: int | None = None
        self._bucket: list[tuple[float, float]] = []   # its fastest (delay, t), fastest first
        self._bucket_count = 0
        self._offset_s = 0.0  # host - device at the origin, seconds (after the origin's own)
        self._drift = 0.0     # d(host - device) / d(device), dimensionless
        self._recent: dict[int, int] = {}   # raw device time -> stamp, for replays
        self._run: list[tuple[int, int, str]] = []   # suspects in a row: (raw, arrival, kind)
        self._undo: tuple | None = None   # the state before the last believed sample
        self._gap = 0            # samples since the last believed one
        self._last_places = 1    # samples from the believed one before it to the last one
        # Device-time steps between consecutive believed samples: the period the device really
        # keeps (a configured rate can be wrong), once there are enough of them.
        self._steps: deque[int] = deque(maxlen=PERIOD_STEPS)
        self._period_ns = self._nominal_ns

    @property
    def period_us(self) -> float | None:
        """Return the sample period the device keeps, us (the configured one until learnt)."""
        return None if self._period_ns is None else self._period_ns / 1000.0

    @property
    def last_raw(self) -> int | None:
        """Return the device time of the last believed sample (None before the first)."""
        return self._last_raw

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

    def stamp(self, arrival_ns: int, device_time_us: int) -> int:
        """Feed one sample; return its stamp (host nanoseconds at which it was taken)."""
        if not 0 <= device_time_us < TIME_MODULO:
            raise ConfigError(f'device time must be a uint32, got {device_time_us!r}')
        self.took_back = False
        self._gap += 1
        if self._last_raw is None:
            return self._believe(self._begin(device_time_us, arrival_ns), device_time_us,
                                 arrival_ns)
        step = signed_step(device_time_us, self._last_raw)
        if step <= 0 and device_time_us in self._recent:
            self.last_device_us, self.last_kind = None, 'replay'
            return self._recent[device_time_us]  # a replay: what was said of it the first time
        period_ns = self._period_ns
        if step < 0 and self._last_was_bad(device_time_us):
            # Behind the last sample, yet after the one before it, and fitting its place
            # there better than the last one did: the last one's time was the bad one (ahead,
            # in a burst that came late enough to hide it). The fit forgets it.
            self._take_back()
            step = signed_step(device_time_us, self._last_raw)
        device_us = self._last_device_us + step
        if device_time_us < BOOT_WINDOW_US <= self._last_raw and (
                step < 0 or step > self._reset_jump_us):
            # Back near zero: behind, or (after 35.8 minutes up, half the wrap) a leap
            # forward that no wrap makes.
            return self._suspect(device_time_us, arrival_ns, 'boot')
        if step <= 0 or (period_ns is not None and step * 1000 < 0.5 * period_ns):
            # Behind the last believed sample, or too soon after it (no sample follows
            # another within half a period).
            return self._suspect(device_time_us, arrival_ns, 'back')
        # Judged against the envelope once its first bucket has closed: before that, the
        # floor is whatever the fastest of the first samples (a burst read from the port's
        # buffer, most of them) says, and the next bucket's samples still improve on it.
        if (self._points and self._residual_s(device_us, arrival_ns)
                < -self._lead_tolerance_s(device_us)):
            return self._suspect(device_time_us, arrival_ns, 'ahead')
        return self._believe(device_us, device_time_us, arrival_ns)

    def _begin(self, device_time_us: int, arrival_ns: int) -> int:
        self._origin_us = device_time_us
        self._origin_ns = arrival_ns
        return device_time_us

    def suspect(self, arrival_ns: int, device_time_us: int) -> int:
        """Stamp a sample known to be out of line (see stamp_burst) by sequence; return it."""
        if self._last_raw is None:
            return self.stamp(arrival_ns, device_time_us)  # nothing yet to be out of line with
        self.took_back = False
        self._gap += 1
        return self._suspect(device_time_us, arrival_ns, 'ahead')

    def _last_was_bad(self, raw: int) -> bool:
        # Places: samples since the believed one before the last (the last took _last_places
        # of them, and _gap more have come since, this one included). A sample's step from
        # there should be a period a place; whichever misses that by more is the bad one.
        if self._undo is None or self._undo[0] is None or self._period_ns is None:
            return False
        before = self._undo[0]
        step = signed_step(raw, before)
        if step <= 0:
            return False
        period_us = self._period_ns / 1000.0
        places = self._last_places + self._gap
        last_miss = abs(signed_step(self._last_raw, before) - self._last_places * period_us)
        return abs(step - places * period_us) < last_miss

    def _take_back(self) -> None:
        (self._last_raw, self._last_device_us, self._bucket_index, self._bucket,
         self._bucket_count, self._points, self._offset_s, self._drift,
         places) = self._undo
        self._gap += self._last_places   # the taken-back sample is one more since the one before
        self._last_places = places
        self._undo = None
        self.suspects += 1
        self.took_back = True

    def _believe(self, device_us: int, raw: int, arrival_ns: int) -> int:
        if self._nominal_ns is not None and self._last_raw is not None and not self._run:
            self._steps.append(device_us - self._last_device_us)
            if len(self._steps) == PERIOD_STEPS:
                self._period_ns = sorted(self._steps)[PERIOD_STEPS // 2] * 1000
        self._run.clear()
        self._undo = (self._last_raw, self._last_device_us, self._bucket_index,
                      list(self._bucket), self._bucket_count, self._points.copy(),
                      self._offset_s, self._drift, self._last_places)
        self._last_places, self._gap = self._gap, 0
        self._last_raw, self._last_device_us = raw, device_us
        self._observe(device_us, arrival_ns)
        # No sample was taken after it arrived: a fit extrapolated past its points (a drift
        # estimate still settling) is held to that.
        stamp = min(self._map(device_us), arrival_ns - self._latency_ns)
        self.last_device_us, self.last_kind = device_us, 'believed'
        return self._said(raw, stamp)

    def _said(self, raw: int, stamp: int) -> int:
        self._last_stamp_ns = stamp
        self._recent[raw] = stamp
        if len(self._recent) > RECENT_TIMES:
            del self._recent[next(iter(self._recent))]  # the oldest: dicts keep their order
        return stamp

    def _suspect(self, raw: int, arrival_ns: int, kind: str) -> int:
        self.suspects += 1
        self._run.append((raw, arrival_ns, kind))
        del self._run[:-SUSPECT_RUN]   # only the newest can make a run
        needed = BOOT_RUN if kind == 'boot' else SUSPECT_RUN
        if len(self._run) >= needed and self._run_agrees(self._run[-needed:],
                                                          self._period_ns or 0):
            return self._adopt_run(self._run[-needed:])
        # Stamped by sequence: a regular stream's sample one period after the one before,
        # unless the stream stopped for longer than a reset jump (a reboot, a long gap): then
        # on arrival, not seconds before it.
        stamp = arrival_ns - self._latency_ns
        if (self._period_ns is not None and self._last_stamp_ns is not None
                and stamp - self._last_stamp_ns <= self._reset_jump_us * 1000):
            stamp = min(self._last_stamp_ns + self._period_ns, stamp)
        self.last_device_us, self.last_kind = None, 'suspect'
        return self._said(raw, stamp)

    @staticmethod
    def _run_agrees(run: list[tuple[int, int, str]], period_ns: int) -> bool:
        # A run the device's clock really made: one kind, device time rising through it, and
        # arrival minus device time steady within SUSPECT_SPREAD_S (random corruption is not).
        if len({kind for _, _, kind in run}) != 1:
            return False
        steps = [signed_step(b[0], a[0]) for a, b in zip(run, run[1:])]
        if any(step <= 0 for step in steps):
            return False
        delays = [arrival - signed_step(raw, run[0][0]) * 1000 for raw, arrival, _ in run]
        return max(delays) - min(delays) <= SUSPECT_SPREAD_S * 1e9 + (len(run) - 1) * period_ns

    def _adopt_run(self, run: list[tuple[int, int, str]]) -> int:
        first_raw, first_arrival, kind = run[0]
        jump_us = abs(signed_step(first_raw, self._last_raw))
        if kind != 'ahead' or jump_us > self._reset_jump_us:
            # A rebooted board, or a clock that moved for good: begin again from the run.
            self.reset()
            device_us = self._begin(first_raw, first_arrival)
        else:
            # A floor lower than the envelope had seen: the run is believed from its start.
            device_us = self._last_device_us + signed_step(first_raw, self._last_raw)
        stamp = 0
        for i, (raw, arrival, _) in enumerate(run):
            if i:
                device_us += signed_step(raw, run[i - 1][0])
            stamp = self._believe(device_us, raw, arrival)
        return stamp

    def _residual_s(self, device_us: int, arrival_ns: int) -> float:
        """Return how far after the fitted line (host - device) the sample arrived, s."""
        t = (device_us - self._origin_us) * 1e-6
        delay = (arrival_ns - self._origin_ns) * 1e-9 - t
        return delay - (self._offset_s + self._drift * t)

    def _lead_tolerance_s(self, device_us: int) -> float:
        # How far below the line a true sample can fall: half a period (within MIN_LEAD_S and
        # DEFAULT_LEAD_S), plus what a drift not yet fitted (or fitted within DRIFT_SLACK)
        # can make of the time since the newest envelope point.
        newest = self._points[-1][0] if self._points else 0.0
        since = max((device_us - self._origin_us) * 1e-6 - newest, 0.0)
        fitted = len(self._points) >= 2 and self._points[-1][0] - self._points[0][0] >= \
            MIN_DRIFT_SPAN_S
        lead = (DEFAULT_LEAD_S if self._period_ns is None
                else min(max(self._period_ns * 0.5e-9, MIN_LEAD_S), DEFAULT_LEAD_S))
        return lead + (DRIFT_SLACK if fitted else self._max_drift) * since

    def _observe(self, device_us: int, arrival_ns: int) -> None:
        t = (device_us - self._origin_us) * 1e-6
        delay = (arrival_ns - self._origin_ns) * 1e-9 - t  # host - device, relative to origin
        index = (device_us - self._origin_us) // self._bucket_us
        if index != self._bucket_index:
            if self._bucket:
                self._points.append(self._bucket_point())
                self._fit()
            self._bucket_index = index
            self._bucket, self._bucket_count = [], 0
        self._bucket_count += 1
        if len(self._bucket) < self._rank:
            bisect.insort(self._bucket, (delay, t))
        elif delay < self._bucket[-1][0]:
            self._bucket.pop()
            bisect.insort(self._bucket, (delay, t))
        if len(self._points) < 2:
            # Too early for a line: the bucket's fastest so far is the best offset there is.
            best = min([p[1] for p in self._points] + [self._bucket_point()[1]])
            self._offset_s, self._drift = best, 0.0

    def _bucket_point(self) -> tuple[float, float]:
        # Not the bucket's very fastest sample: its bucket_rank-th fastest (of half its samples,
        # when it has few), so that a corrupt time that slipped past the judgement cannot set
        # the floor for the whole window.
        delay, t = self._bucket[min(self._rank, (self._bucket_count + 1) // 2) - 1]
        return t, delay

    def _fit(self) -> None:
        if len(self._points) < 2:
            return
        t, delay = np.array(self._points).T
        slope = 0.0
        if np.ptp(t) >= MIN_DRIFT_SPAN_S:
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


def signed_step(raw: int, last_raw: int) -> int:
    """Return raw - last_raw in wrapping uint32 microseconds, as the shorter way round.

    Forward across the wrap is a small positive step; a step back is negative, never a wrap.
    """
    step = (raw - last_raw) % TIME_MODULO
    return step - TIME_MODULO if step >= TIME_MODULO // 2 else step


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

    With device times, every sample is fed to the mapper, except that a sample off the burst's
    longest rising run of device times (one time ahead of the samples after it) is stamped as
    a suspect: within a burst, the samples that follow tell which one is out of line. Since
    the mapping after the whole burst is the best one, the samples it believed since its last
    restart are then restamped from the newest of them by their device-time differences (at
    the estimated drift), and a suspect between two of them goes as far between them as its
    place in the burst; the others (replays, samples from before a reboot) keep the stamps it
    gave them. Without device times (or with an ArrivalClock) the newest is stamped on arrival
    and the earlier ones back-dated by the nominal ``period_ns``: the burst came out of the
    device's buffer, one sample per period.
    """
    n = len(device_times_us)
    if not isinstance(clock, DeviceClockMapper) or any(t is None for t in device_times_us):
        newest = (clock.stamp(arrival_ns) if isinstance(clock, ArrivalClock)
                  else arrival_ns - clock.latency_ns)
        return [newest - (n - 1 - i) * period_ns for i in range(n)]
    out_of_line = off_the_rising_run(clock.last_raw, device_times_us, clock.period_us)
    stamps: list[int] = []
    seen: list[tuple[int, int | None, str]] = []   # (resets, unwrapped time, kind) per sample
    for i, t in enumerate(device_times_us):
        stamps.append(clock.suspect(arrival_ns, t) if i in out_of_line
                      else clock.stamp(arrival_ns, t))
        if clock.took_back:   # the last believed sample of this burst was bad after all
            j = next((j for j in range(i - 1, -1, -1) if seen[j][2] == 'believed'), None)
            if j is not None:
                seen[j] = (seen[j][0], None, 'suspect')
        seen.append((clock.resets, clock.last_device_us, clock.last_kind))
    if n > 1:
        current = [(device_us, i) for i, (resets, device_us, kind) in enumerate(seen)
                   if resets == clock.resets and kind == 'believed']
        if len(current) > 1:
            anchor_us, anchor = max(current)
            scale = 1000.0 * (1.0 + clock.drift_ppm * 1e-6)
            for device_us, i in current:
                stamps[i] = stamps[anchor] - round((anchor_us - device_us) * scale)
        _place_suspects(stamps, [kind for _, _, kind in seen], sorted(i for _, i in current),
                        clock.period_us, arrival_ns - clock.latency_ns)
    return stamps


def _place_suspects(stamps: list[int], kinds: list[str], kept: list[int],
                    period_us: float | None, latest_ns: int) -> None:
    # A suspect goes where its place in the burst says, a period a place: between the believed
    # samples around it, or from the nearest one on its side, never after ``latest_ns``.
    # Replays keep the stamps of what they repeat (the drivers drop them).
    if not kept:
        return
    period_ns = round(period_us * 1000.0) if period_us else None
    for i, kind in enumerate(kinds):
        if kind != 'suspect':
            continue
        before = max((k for k in kept if k < i), default=None)
        after = min((k for k in kept if k > i), default=None)
        if before is not None and after is not None:
            share = (i - before) / (after - before)
            stamps[i] = stamps[before] + round(share * (stamps[after] - stamps[before]))
        elif period_ns is None:
            continue
        elif after is not None:
            stamps[i] = stamps[after] - (after - i) * period_ns
        else:
            stamps[i] = min(stamps[before] + (i - before) * period_ns, latest_ns)


def off_the_rising_run(last_raw: int | None, device_times_us: list[int],
                       period_us: float | None = None) -> set[int]:
    """Return the indices of a burst's samples that are off its longest rising run of times.

    Times are taken as steps after ``last_raw`` (the mapper's last believed sample; the run
    starts there). Samples at or behind it are left to the mapper, and with fewer than three
    after it no majority can say which one is out of line. Of runs equally long, the one whose
    steps best match the samples' places in the burst (a period a place, ``period_us``) wins:
    a corrupt time can fall between two genuine ones and make a run as long as theirs.
    """
    if last_raw is None:
        return set()
    after = [(i, signed_step(t, last_raw)) for i, t in enumerate(device_times_us)]
    after = [(i, step) for i, step in after if step > 0]
    if len(after) < 3:
        return set()
    period = period_us or 0.0

    def misfit(gap_us: int, places: int) -> float:
        return abs(gap_us - places * period) / period if period else 0.0

    # best[k]: (length, -misfit) of the best run ending at after[k], and where it came from.
    best: list[tuple[int, float]] = []
    came_from: list[int | None] = []
    for k, (i, step) in enumerate(after):
        score, origin = (1, -misfit(step, i + 1)), None
        for m in range(max(0, k - RUN_LOOKBACK), k):
            j, earlier = after[m]
            if earlier < step:
                length, cost = best[m]
                candidate = (length + 1, cost - misfit(step - earlier, i - j))
                if candidate > score:
                    score, origin = candidate, m
        best.append(score)
        came_from.append(origin)
    k: int | None = max(range(len(after)), key=best.__getitem__)
    run = set()
    while k is not None:
        run.add(after[k][0])
        k = came_from[k]
    return {i for i, _ in after if i not in run}
