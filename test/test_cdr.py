"""The estimator's CDR fast paths against rclpy's own serialisation, field by field."""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from hypothesis import given
from hypothesis import strategies as st
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu

from softgrip_ros import conversions

FRAMES = st.text(alphabet='abcdefghij_/0123456789', max_size=20)
STAMPS = st.integers(0, 2**31 * 1_000_000_000 - 1)
FLOATS = st.floats(allow_nan=False)


def fields(msg) -> list[float]:
    """Return the float64 fields of a Header-then-doubles message, in declaration order."""
    if isinstance(msg, PoseStamped):
        p, q = msg.pose.position, msg.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    if isinstance(msg, TwistStamped):
        a, b = msg.twist.linear, msg.twist.angular
    elif isinstance(msg, WrenchStamped):
        a, b = msg.wrench.force, msg.wrench.torque
    else:
        return [msg.vector.x, msg.vector.y, msg.vector.z]
    return [a.x, a.y, a.z, b.x, b.y, b.z]


@pytest.mark.parametrize('kind, count', [(PoseStamped, 7), (TwistStamped, 6),
                                         (WrenchStamped, 6), (Vector3Stamped, 3)])
@given(frame=FRAMES, stamp=STAMPS, values=st.lists(FLOATS, min_size=7, max_size=7))
def test_encoding_is_what_rclpy_reads_and_writes(kind, count, frame, stamp, values):
    data = conversions.StampedDoubles(frame, count).encode(stamp, values[:count])
    msg = deserialize_message(data, kind)
    assert msg.header.frame_id == frame
    assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp
    assert fields(msg) == values[:count]
    reference = serialize_message(msg)
    assert len(reference) == len(data)
    # rclpy leaves alignment padding as it finds it; every other byte must agree.
    offset = conversions._doubles_offset(len(frame.encode()))
    assert reference[:4 + 12 + len(frame)] == data[:4 + 12 + len(frame)]
    assert reference[4 + offset:] == data[4 + offset:]


@given(frame=FRAMES, stamp=STAMPS, values=st.lists(FLOATS, min_size=4, max_size=4))
def test_decoding_reads_the_stamp_and_leading_doubles_of_rclpy_messages(frame, stamp, values):
    imu = Imu(header=conversions.header(stamp, frame))
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = values
    imu.angular_velocity.x = 7.0
    assert conversions.decode_stamped_doubles(serialize_message(imu), 4) == (stamp,
                                                                              tuple(values))
    wrench = conversions.wrench_stamped(values[:3], (1.0, 2.0, 3.0), stamp, frame)
    assert conversions.decode_stamped_doubles(serialize_message(wrench), 3) == (
        stamp, tuple(values[:3]))


@pytest.mark.parametrize('data, message', [
    (b'\x00\x01\x00\x00\x01\x00', 'too short'),
    (b'\x07\x07\x00\x00' + bytes(40), 'not a plain CDR message')])
def test_bad_bytes_are_a_value_error(data, message):
    with pytest.raises(ValueError, match=message):
        conversions.decode_stamped_doubles(data, 3)


@pytest.mark.parametrize('orientation_stddev', [None, 0.01])
@given(frame=FRAMES, stamp=STAMPS, values=st.lists(FLOATS, min_size=10, max_size=10),
       stddevs=st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 10.0)))
def test_the_imu_encoder_writes_the_filled_template(orientation_stddev, frame, stamp, values,
                                                     stddevs):
    template = conversions.imu_template(frame, stddevs[0], stddevs[1], orientation_stddev)
    accel, gyro, quaternion = tuple(values[:3]), tuple(values[3:6]), tuple(values[6:])
    with_orientation = orientation_stddev is not None
    data = conversions.ImuEncoder(template).encode(
        stamp, accel, gyro, quaternion if with_orientation else None)
    msg = deserialize_message(data, Imu)
    assert msg.header.frame_id == frame
    assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp
    a, w, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
    assert (a.x, a.y, a.z) == accel and (w.x, w.y, w.z) == gyro
    expected_q = quaternion if with_orientation else (0.0, 0.0, 0.0, 0.0)
    assert (q.x, q.y, q.z, q.w) == expected_q
    for name in ('orientation_covariance', 'angular_velocity_covariance',
                 'linear_acceleration_covariance'):
        assert list(getattr(msg, name)) == list(getattr(template, name))
    assert msg.orientation_covariance[0] == (-1.0 if not with_orientation
                                             else orientation_stddev ** 2)
