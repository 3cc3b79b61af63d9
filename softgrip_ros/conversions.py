"""Core values to ROS messages: one pure module, so node files stay glue.

Imports message types only (no rclpy), and every function is a plain typed conversion that
tests call without a ROS context. Units are REP 103's SI throughout.
"""

from __future__ import annotations

import struct

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
import numpy as np
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu, JointState, Temperature
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension

from softgrip_ros.model.grasp import FloatArray


def header(stamp_ns: int, frame_id: str) -> Header:
    """Return a header stamped at ``stamp_ns`` (nanoseconds of the ROS clock)."""
    msg = Header(frame_id=frame_id)
    msg.stamp.sec, msg.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return msg


def pose_values(pose: FloatArray) -> tuple[float, ...]:
    """Return a displacement screw [d; theta] as PoseStamped's 7 doubles (position, x y z w)."""
    x, y, z, w = Rotation.from_rotvec(np.asarray(pose[3:], dtype=float)).as_quat()
    return (*(float(v) for v in pose[:3]), float(x), float(y), float(z), float(w))


def pose_stamped(pose: FloatArray, stamp_ns: int, frame_id: str) -> PoseStamped:
    """Return a displacement screw [d; theta] as a pose (theta read as a rotation vector)."""
    msg = PoseStamped(header=header(stamp_ns, frame_id))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose[:3])
    x, y, z, w = Rotation.from_rotvec(np.asarray(pose[3:], dtype=float)).as_quat()
    msg.pose.orientation.x, msg.pose.orientation.y = float(x), float(y)
    msg.pose.orientation.z, msg.pose.orientation.w = float(z), float(w)
    return msg


def twist_stamped(twist: FloatArray, stamp_ns: int, frame_id: str) -> TwistStamped:
    """Return [v; omega] (m/s, rad/s) as a twist."""
    msg = TwistStamped(header=header(stamp_ns, frame_id))
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(v) for v in twist[:3])
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (
        float(v) for v in twist[3:])
    return msg


def wrench_stamped(force: FloatArray, torque: FloatArray, stamp_ns: int,
                   frame_id: str) -> WrenchStamped:
    """Return a force (N) and torque (N*m) as a wrench."""
    msg = WrenchStamped(header=header(stamp_ns, frame_id))
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in force)
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(v) for v in torque)
    return msg


def joint_state(names: list[str], position: FloatArray, velocity: FloatArray,
                effort: FloatArray, stamp_ns: int) -> JointState:
    """Return linear joints (m, m/s, N) as a joint state."""
    return JointState(header=header(stamp_ns, ''), name=list(names),
                      position=[float(v) for v in position],
                      velocity=[float(v) for v in velocity],
                      effort=[float(v) for v in effort])


def diagnostic_status(name: str, hardware_id: str, level: bytes, message: str,
                      values: dict[str, object]) -> DiagnosticStatus:
    """Return one diagnostics entry; ``level`` is DiagnosticStatus.OK, WARN, ERROR or STALE."""
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id,
                            message=message,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def imu_template(frame_id: str, accel_stddev: float, gyro_stddev: float,
                 orientation_stddev: float | None) -> Imu:
    """Return an Imu message with frame and diagonal covariances set, for :class:`ImuEncoder`.

    ``orientation_stddev`` None marks the orientation as absent (``orientation_covariance[0]``
    = -1, REP 145's data_raw).
    """
    msg = Imu(header=Header(frame_id=frame_id))
    for covariance, stddev in ((msg.linear_acceleration_covariance, accel_stddev),
                               (msg.angular_velocity_covariance, gyro_stddev)):
        covariance[0] = covariance[4] = covariance[8] = stddev * stddev
    if orientation_stddev is None:
        msg.orientation_covariance[0] = -1.0
        msg.orientation.w = 0.0  # all zeros with covariance -1: no orientation
    else:
        variance = orientation_stddev * orientation_stddev
        covariance = msg.orientation_covariance
        covariance[0] = covariance[4] = covariance[8] = variance
    return msg


class ImuEncoder:
    """Encodes IMU samples to CDR bytes after a template from :func:`imu_template`.

    An Imu is a Header and then 37 float64 (orientation, its covariance, angular velocity, its
    covariance, linear acceleration, its covariance), so it packs like :class:`StampedDoubles`:
    about 2 us a sample, where rclpy's conversion of a filled Imu costs about 15 us, and the
    driver publishes two per sample at 1 kHz. The bytes equal rclpy's serialisation of the
    template filled with the same values (test_cdr.py).
    """

    def __init__(self, template: Imu) -> None:
        self._out = StampedDoubles(template.header.frame_id, 37)
        self._orientation = tuple(float(v) for v in (
            template.orientation.x, template.orientation.y, template.orientation.z,
            template.orientation.w))
        self._orientation_covariance = tuple(float(v) for v in template.orientation_covariance)
        self._gyro_covariance = tuple(float(v) for v in template.angular_velocity_covariance)
        self._accel_covariance = tuple(float(v)
                                       for v in template.linear_acceleration_covariance)

    def encode(self, stamp_ns: int, accel: tuple[float, float, float],
               gyro: tuple[float, float, float],
               orientation: tuple[float, float, float, float] | None = None) -> bytes:
        """Return one sample (m/s^2, rad/s; orientation x, y, z, w, or the template's) as CDR."""
        return self._out.encode(stamp_ns, (
            *(orientation if orientation is not None else self._orientation),
            *self._orientation_covariance, *gyro, *self._gyro_covariance, *accel,
            *self._accel_covariance))


def temperature(stamp_ns: int, celsius: float, frame_id: str, variance: float = 0.0
                ) -> Temperature:
    """Return a temperature reading (degrees C)."""
    return Temperature(header=header(stamp_ns, frame_id), temperature=float(celsius),
                       variance=float(variance))


def labelled_matrix(matrix: FloatArray, row_label: str, column_label: str
                    ) -> Float64MultiArray:
    """Return a 2-D matrix row-major, its dimensions labelled (e.g. what rows and columns are)."""
    rows, columns = matrix.shape
    msg = Float64MultiArray(data=[float(v) for v in matrix.reshape(-1)])
    msg.layout.dim = [MultiArrayDimension(label=row_label, size=rows, stride=rows * columns),
                      MultiArrayDimension(label=column_label, size=columns, stride=columns)]
    return msg


# Fast paths for the estimator's streams ------------------------------------------------------
# rclpy converts a message between Python and C field by field: about 17 us to publish a
# PoseStamped here and more to take an Imu, against a few for the model's whole update. The
# messages on the estimator's hot paths are a std_msgs/Header followed only by float64 fields,
# whose CDR encoding (XCDR1, as Fast DDS writes it) is fixed: so they are packed and unpacked
# with struct, and the tests hold every byte to rclpy.serialization's.

_CDR_LE = b'\x00\x01\x00\x00'  # encapsulation: plain CDR, little-endian
_CDR_BE = b'\x00\x00\x00\x00'


def _doubles_offset(frame_length: int) -> int:
    # After the encapsulation: sec, nanosec, the string's length (uint32), its bytes and NUL,
    # then padding to the 8-byte alignment of a float64 (counted from after the encapsulation).
    end = 12 + frame_length + 1
    return (end + 7) // 8 * 8


class StampedDoubles:
    """Encodes one message type whose fields are a Header then ``count`` float64, to CDR bytes.

    PoseStamped (7: position, orientation), TwistStamped and WrenchStamped (6) and
    Vector3Stamped (3) are such types. ``encode`` returns what ``Publisher.publish`` takes as a
    serialized message.
    """

    def __init__(self, frame_id: str, count: int) -> None:
        frame = frame_id.encode('utf-8') + b'\x00'
        pad = _doubles_offset(len(frame) - 1) - 12 - len(frame)
        self._struct = struct.Struct(f'<iII{len(frame)}s{pad}x{count}d')
        self._frame = frame
        self.count = count

    def encode(self, stamp_ns: int, values: list[float] | tuple[float, ...]) -> bytes:
        """Return the message stamped at ``stamp_ns`` holding ``values``, CDR-encoded."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        return _CDR_LE + self._struct.pack(sec, nanosec, len(self._frame), self._frame, *values)


def decode_stamped_doubles(data: bytes, count: int) -> tuple[int, tuple[float, ...]]:
    """Return (stamp ns, the first ``count`` float64 after the Header) of a CDR message.

    Works for any message that starts with a Header and then float64 fields: WrenchStamped's
    force, Imu's orientation. Raises ValueError on bytes too short to hold them.
    """
    head = data[:4]
    if head == _CDR_LE:
        order = '<'
    elif head == _CDR_BE:
        order = '>'
    else:
        raise ValueError(f'not a plain CDR message (encapsulation {bytes(head)!r})')
    try:
        sec, nanosec, length = struct.unpack_from(order + 'iII', data, 4)
        values = struct.unpack_from(f'{order}{count}d', data,
                                    4 + _doubles_offset(max(length, 1) - 1))
    except struct.error:
        raise ValueError(f'a message of {len(data)} bytes is too short') from None
    return sec * 1_000_000_000 + nanosec, values
