"""The frozen-sensor detector: a run of identical readings, which noisy real data never gives."""

from __future__ import annotations

import pytest

from softgrip_ros.devices.frozen import FrozenDetector


def test_frozen_from_the_limit_th_repeat_and_free_at_the_first_change():
    detector = FrozenDetector(3)
    assert [detector.update(r) for r in (5, 6, 6, 6)] == [False, False, False, False]
    assert detector.update(6) is True and detector.repeats == 3
    assert detector.update(6) is True
    assert detector.update(7) is False and detector.repeats == 0


def test_noise_never_freezes_and_tuples_compare_whole():
    detector = FrozenDetector(2)
    readings = [((1, 2, 3), (0, 0, k % 2)) for k in range(100)]   # one LSB of noise
    assert not any(detector.update(r) for r in readings)
    assert detector.update(readings[-1]) is False and detector.update(readings[-1]) is True


def test_zero_turns_it_off_and_reset_forgets():
    off = FrozenDetector(0)
    assert not any(off.update(1) for _ in range(1000))
    detector = FrozenDetector(1)
    detector.update(1)
    assert detector.update(1)
    detector.reset()
    assert not detector.update(1)
    with pytest.raises(ValueError):
        FrozenDetector(-1)
