"""Core values to ROS messages: one pure module, so node files stay glue.

Imports message types only (no rclpy), and every function is a plain typed conversion that
tests call without a ROS context. Units are REP 103's SI throughout.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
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
    """Return an Imu message with frame and diagonal covariances set, for :func:`fill_imu`.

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


def fill_imu(msg: Imu, stamp_ns: int, accel: tuple[float, float, float],
             gyro: tuple[float, float, float],
             orientation: tuple[float, float, float, float] | None = None) -> Imu:
    """Write one sample (m/s^2, rad/s; orientation as x, y, z, w) into ``msg`` and return it.

    Filling a kept message costs about 2.5 us; building an Imu costs about 21 us, which at
    1 kHz is most of a driver's budget. A publisher serialises on publish, so reuse is safe.
    """
    stamp = msg.header.stamp
    stamp.sec, stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    a = msg.linear_acceleration
    a.x, a.y, a.z = accel
    w = msg.angular_velocity
    w.x, w.y, w.z = gyro
    if orientation is not None:
        q = msg.orientation
        q.x, q.y, q.z, q.w = orientation
    return msg


def temperature(stamp_ns: int, celsius: float, frame_id: str, variance: float = 0.0
                ) -> Temperature:
    """Return a temperature reading (degrees C)."""
    return Temperature(header=header(stamp_ns, frame_id), temperature=float(celsius),
                       variance=float(variance))


def stamp_ns(header: Header) -> int:
    """Return a header's stamp as nanoseconds."""
    stamp = header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _set_stamp(header: Header, stamp_ns: int) -> None:
    stamp = header.stamp
    stamp.sec, stamp.nanosec = divmod(stamp_ns, 1_000_000_000)


def fill_pose(msg: PoseStamped, stamp_ns: int, position: list[float],
              quaternion: tuple[float, float, float, float]) -> PoseStamped:
    """Write a position (m) and orientation (x, y, z, w) into a kept PoseStamped, like fill_imu."""
    _set_stamp(msg.header, stamp_ns)
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = position
    q.x, q.y, q.z, q.w = quaternion
    return msg


def fill_screw(msg: TwistStamped, stamp_ns: int, screw: list[float]) -> TwistStamped:
    """Write a displacement screw [d; theta] (m, rad) into a kept TwistStamped.

    geometry_msgs has no screw message; a twist has the same six slots (linear, angular), and
    the topic's documentation says it is a displacement, not a velocity.
    """
    _set_stamp(msg.header, stamp_ns)
    linear, angular = msg.twist.linear, msg.twist.angular
    linear.x, linear.y, linear.z, angular.x, angular.y, angular.z = screw
    return msg


def fill_wrench(msg: WrenchStamped, stamp_ns: int, force: list[float],
                torque: list[float]) -> WrenchStamped:
    """Write a force (N) and torque (N*m) into a kept WrenchStamped."""
    _set_stamp(msg.header, stamp_ns)
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z = force
    t.x, t.y, t.z = torque
    return msg


def fill_vector3(msg: Vector3Stamped, stamp_ns: int, vector: list[float]) -> Vector3Stamped:
    """Write a 3-vector into a kept Vector3Stamped."""
    _set_stamp(msg.header, stamp_ns)
    v = msg.vector
    v.x, v.y, v.z = vector
    return msg


def labelled_matrix(matrix: FloatArray, row_label: str, column_label: str
                    ) -> Float64MultiArray:
    """Return a 2-D matrix row-major, its dimensions labelled (e.g. what rows and columns are)."""
    rows, columns = matrix.shape
    msg = Float64MultiArray(data=[float(v) for v in matrix.reshape(-1)])
    msg.layout.dim = [MultiArrayDimension(label=row_label, size=rows, stride=rows * columns),
                      MultiArrayDimension(label=column_label, size=columns, stride=columns)]
    return msg
