"""A gravity-aided orientation filter for the cube's IMU: Mahony's complementary filter.

Gyro rates are integrated into a quaternion; the accelerometer, when it reads close to 1 g,
pulls the estimated "up" towards the measured one through a proportional gain, and an integral
gain estimates the gyro's bias on the two axes gravity can observe (yaw bias is not observable
without a magnetometer, and the MPU6050 has none: yaw drifts with what calibration left).

Written with plain floats rather than scipy's Rotation: composing one Rotation per sample costs
about 76 us here, most of a 1 kHz driver's budget, against about 5 us for these few lines.
scipy's Rotation remains the reference the tests hold this filter to.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from softgrip_ros.errors import ConfigError
from softgrip_ros.parameters import Param

GRAVITY = 9.80665

Quaternion = tuple[float, float, float, float]  # (x, y, z, w), as geometry_msgs orders it


#: The filter's gains as the IMU driver's parameters (softgrip_ros/parameters.py).
FILTER_PARAMETERS = (
    Param('filter_gain', 1.0, 'tilt correction towards gravity, 1/s', 0.0, 100.0),
    Param('filter_bias_gain', 0.05, 'gyro bias learning, 1/s^2', 0.0, 10.0),
    Param('filter_accel_rejection', 0.1, 'ignore the accelerometer while |a| is off 1 g by '
          'more than this fraction', 0.0, 1.0),
)
_DEFAULT = {p.name: p.default for p in FILTER_PARAMETERS}


@dataclass(frozen=True)
class FilterGains:
    """``gain`` (1/s) corrects tilt towards gravity; ``bias_gain`` (1/s^2) learns gyro bias.

    ``accel_rejection``: the accelerometer is ignored while its magnitude is off 1 g by more
    than this fraction (the cube being shaken, not tilted).
    """

    gain: float = _DEFAULT['filter_gain']
    bias_gain: float = _DEFAULT['filter_bias_gain']
    accel_rejection: float = _DEFAULT['filter_accel_rejection']

    def __post_init__(self) -> None:
        for name in ('gain', 'bias_gain', 'accel_rejection'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ConfigError(f'filter {name} must be a finite number >= 0, got {value!r}')


def _multiply(a: tuple, b: tuple) -> tuple:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


class OrientationFilter:
    """Mahony's filter; see the module docstring. Internally (w, x, y, z), body to world."""

    def __init__(self, gains: FilterGains | None = None) -> None:
        self.gains = gains or FilterGains()
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._reference_inverse = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.initialised = False
        self.rejected = 0

    def reset(self) -> None:
        """Forget the orientation and bias estimate; the next sample starts again."""
        self._q = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.initialised = False

    def _level(self, ax: float, ay: float, az: float) -> None:
        # Roll and pitch from gravity, yaw zero: the start of every estimate.
        roll = math.atan2(ay, az)
        pitch = math.atan2(-ax, math.hypot(ay, az))
        cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
        cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
        self._q = (cr * cp, sr * cp, cr * sp, -sr * sp)
        self.initialised = True

    def update(self, gyro: tuple[float, float, float], accel: tuple[float, float, float],
               dt: float) -> None:
        """Advance by one sample: rates (rad/s) and specific force (m/s^2), sensor axes."""
        ax, ay, az = accel
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if not self.initialised:
            if norm > 0.0:
                self._level(ax, ay, az)
            return
        if not 0.0 < dt < 1.0:
            return  # a gap or a stamp out of order: integrating it would be a guess
        g = self.gains
        bx, by, bz = self.bias
        wx, wy, wz = gyro[0] - bx, gyro[1] - by, gyro[2] - bz
        qw, qx, qy, qz = self._q
        if norm > 0.0 and abs(norm / GRAVITY - 1.0) <= g.accel_rejection:
            ax, ay, az = ax / norm, ay / norm, az / norm
            # Up as the estimate sees it, in sensor axes (third row of the rotation matrix).
            vx = 2.0 * (qx * qz - qw * qy)
            vy = 2.0 * (qy * qz + qw * qx)
            vz = qw * qw - qx * qx - qy * qy + qz * qz
            ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
            if g.bias_gain > 0.0:
                self.bias = [bx - g.bias_gain * ex * dt, by - g.bias_gain * ey * dt,
                             bz - g.bias_gain * ez * dt]
            wx, wy, wz = wx + g.gain * ex, wy + g.gain * ey, wz + g.gain * ez
        else:
            self.rejected += 1
        h = 0.5 * dt
        qw, qx, qy, qz = (qw - h * (qx * wx + qy * wy + qz * wz),
                          qx + h * (qw * wx + qy * wz - qz * wy),
                          qy + h * (qw * wy - qx * wz + qz * wx),
                          qz + h * (qw * wz + qx * wy - qy * wx))
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._q = (qw * n, qx * n, qy * n, qz * n)

    def set_reference(self) -> None:
        """Make the current orientation the reference: :meth:`orientation` reads identity."""
        qw, qx, qy, qz = self._q
        self._reference_inverse = (qw, -qx, -qy, -qz)

    def clear_reference(self) -> None:
        """Report orientation against gravity again (yaw from the start)."""
        self._reference_inverse = (1.0, 0.0, 0.0, 0.0)

    def orientation(self) -> Quaternion:
        """Return the orientation relative to the reference as (x, y, z, w)."""
        w, x, y, z = _multiply(self._reference_inverse, self._q)
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z  # one hemisphere, so plots do not jump
        return (x, y, z, w)


def rotation_angle(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Return the angle (rad) of the rotation between two unit quaternions (either order)."""
    dot = abs(sum(x * y for x, y in zip(a, b)))
    return 2.0 * math.acos(min(1.0, dot))
