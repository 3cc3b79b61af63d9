"""A frozen sensor: the same reading again and again, which real, noisy data never gives.

A stuck ADC, a board that keeps resending its last sample, or a firmware that lost its sensor
but not its serial loop all produce fresh, well-stamped frames with one value. Stamps cannot
catch that; repetition can. An HX711 at 80 Hz carries tens of counts of noise and an MPU6050
a few LSB on every axis, so a run of identical raw readings far shorter than a second means the
sensor is not being read.
"""

from __future__ import annotations

from collections.abc import Hashable


class FrozenDetector:
    """Counts identical consecutive readings; frozen from ``limit`` repeats on (0: never)."""

    def __init__(self, limit: int) -> None:
        if limit < 0:
            raise ValueError(f'limit must be 0 (off) or positive, got {limit}')
        self.limit = limit
        self.repeats = 0
        self._last: Hashable | None = None

    def update(self, reading: Hashable) -> bool:
        """Take the next raw reading; return whether the sensor now counts as frozen."""
        if reading == self._last:
            self.repeats += 1
        else:
            self.repeats, self._last = 0, reading
        return self.frozen

    @property
    def frozen(self) -> bool:
        """Whether the last ``limit`` readings repeated the one before them."""
        return bool(self.limit) and self.repeats >= self.limit

    def reset(self) -> None:
        """Forget the readings (a reconnect: the next one starts a new run)."""
        self.repeats, self._last = 0, None
