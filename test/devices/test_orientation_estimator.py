"""The orientation filter against scipy's Rotation: tilt from gravity, turns from rates, bias."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from softgrip_ros.devices.orientation_estimator import FilterGains, OrientationFilter
from softgrip_ros.errors import ConfigError

G = 9.80665


def specific_force(rotation: Rotation) -> tuple:
    """Return what a still accelerometer in this orientation reads: +g up, in sensor axes."""
    return tuple(rotation.inv().apply([0.0, 0.0, G]))


def angle_between(q_xyzw, rotation: Rotation) -> float:
    return (Rotation.from_quat(q_xyzw) * rotation.inv()).magnitude()


def test_a_still_tilted_sensor_reads_its_tilt():
    tilt = Rotation.from_euler('xy', [0.3, -0.2])
    f = OrientationFilter()
    for _ in range(10):
        f.update((0.0, 0.0, 0.0), specific_force(tilt), 0.001)
    assert angle_between(f.orientation(), tilt) < 1e-9


def test_rates_integrate_into_the_turn_scipy_composes():
    f = OrientationFilter(FilterGains(gain=0.0, bias_gain=0.0))
    truth = Rotation.identity()
    f.update((0.0, 0.0, 0.0), (0.0, 0.0, G), 0.001)
    rate = np.array([0.4, -0.3, 1.0])  # rad/s, body axes
    for _ in range(1000):
        truth = truth * Rotation.from_rotvec(rate * 0.001)
        f.update(tuple(rate), specific_force(truth), 0.001)
    assert angle_between(f.orientation(), truth) < 1e-4


def test_gravity_pulls_a_wrong_start_back_and_learns_the_tilt_axes_bias():
    bias = (0.02, -0.015, 0.0)  # rad/s
    f = OrientationFilter(FilterGains(gain=2.0, bias_gain=0.5))
    still = Rotation.from_euler('x', 0.1)
    f.update((0.0, 0.0, 0.0), (0.0, 0.0, G), 0.001)  # starts level: 0.1 rad off
    for _ in range(30000):  # 30 s at 1 kHz
        f.update(bias, specific_force(still), 0.001)
    # Tilt is what gravity observes (yaw drifts while the bias is being learnt).
    up, true_up = (r.inv().apply([0.0, 0.0, 1.0])
                   for r in (Rotation.from_quat(f.orientation()), still))
    assert math.acos(min(1.0, float(up @ true_up))) < 2e-3
    assert f.bias[:2] == pytest.approx(bias[:2], abs=2e-3)


def test_shaking_is_not_taken_for_tilt():
    f = OrientationFilter(FilterGains(accel_rejection=0.1))
    f.update((0.0, 0.0, 0.0), (0.0, 0.0, G), 0.001)
    f.update((0.0, 0.0, 0.0), (5.0, 0.0, G), 0.001)  # |a| 12 % over 1 g: a push, not a tilt
    assert f.rejected == 1
    assert angle_between(f.orientation(), Rotation.identity()) < 1e-12


def test_the_reference_makes_the_current_orientation_identity():
    tilt = Rotation.from_euler('y', 0.25)
    f = OrientationFilter()
    f.update((0.0, 0.0, 0.0), specific_force(tilt), 0.001)
    f.set_reference()
    assert angle_between(f.orientation(), Rotation.identity()) < 1e-12
    f.clear_reference()
    assert angle_between(f.orientation(), tilt) < 1e-9


@pytest.mark.parametrize('field', ['gain', 'bias_gain', 'accel_rejection'])
def test_bad_gains_are_refused(field):
    with pytest.raises(ConfigError, match=field):
        FilterGains(**{field: -1.0})
    with pytest.raises(ConfigError, match=field):
        FilterGains(**{field: math.nan})
