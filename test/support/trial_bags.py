"""A small trial bag written without ROS, that `softgrip report` and `calibrate` accept.

Real MCAP segments from the project's BagWriter, real CDR messages from rclpy: one
configuration of the installed rig at 30 N, F1 held at 0, 2 and 4 N for a second each, the
cube turning in proportion. What the report reads is all there; nothing else is. Tests of
broken bags start from it and break it.
"""

from __future__ import annotations

import json
from pathlib import Path

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation
from std_msgs.msg import String

from softgrip_ros.trials.bag import BagWriter, Topic, offered_qos
from softgrip_ros.trials.report import EVENT_TOPIC, TOPICS

RIG_TEXT = (Path(__file__).resolve().parents[2] / 'config/rig.yaml').read_text()
#: Per newton of F1: the cube's x shift (m) and its turns about y and z (rad).
RESPONSE = (-7e-5, -1.0e-3, 1.0e-3)
RATE = 50.0


def _stamped(message, t: float):
    message.header.stamp.sec, message.header.stamp.nanosec = int(t), int((t % 1.0) * 1e9)
    return message


def write_trial_bag(path: Path, steps: tuple[float, ...] = (0.0, 2.0, 4.0)) -> Path:
    """Write the bag at ``path`` (a folder that must not exist); return ``path``."""
    writer = BagWriter(path, segment_seconds=1e6, custom_data={
        'softgrip.protocol': 'tiny', 'softgrip.rigs': json.dumps({'a': RIG_TEXT}),
        'softgrip.pose_topic': '/fake_rig/truth/pose'})
    volatile = (offered_qos(True, False),)
    kinds = {'displacement': 'geometry_msgs/msg/TwistStamped',
             'inferred': 'geometry_msgs/msg/WrenchStamped',
             'imu_rotation': 'geometry_msgs/msg/Vector3Stamped',
             'push': 'geometry_msgs/msg/WrenchStamped',
             'grasp': 'geometry_msgs/msg/WrenchStamped'}
    index = {name: writer.add_topic(Topic(topic, kinds[name], volatile))
             for name, topic in TOPICS.items()}
    pose = writer.add_topic(Topic('/fake_rig/truth/pose', 'geometry_msgs/msg/PoseStamped',
                                  volatile))
    events = writer.add_topic(Topic(EVENT_TOPIC, 'std_msgs/msg/String', volatile))

    def event(t: float, **fields) -> None:
        data = json.dumps({'configuration': 'a', 'attempt': 1, 'time': t, **fields})
        writer.write(events, round(t * 1e9), serialize_message(String(data=data)))

    t = 10.0
    for k, f1 in enumerate((0.0, *steps)):
        end = 11.0 + 1.0 * k
        while t < end:
            t += 1.0 / RATE
            stamp = round(t * 1e9)
            dx, thy, thz = (r * f1 for r in RESPONSE)
            turn = Rotation.from_rotvec([0.0, thy, thz]).as_quat()
            p = _stamped(PoseStamped(), t)
            p.pose.position.x, p.pose.position.y = 0.01 + dx, 0.0
            (p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
             p.pose.orientation.w) = (float(v) for v in turn)
            writer.write(pose, stamp, serialize_message(p))
            d = _stamped(TwistStamped(), t)
            d.twist.linear.x, d.twist.angular.y, d.twist.angular.z = dx, thy, thz
            writer.write(index['displacement'], stamp, serialize_message(d))
            for name, value in (('inferred', -f1), ('push', f1), ('grasp', 30.0)):
                w = _stamped(WrenchStamped(), t)
                w.wrench.force.x = value
                writer.write(index[name], stamp, serialize_message(w))
            v = _stamped(Vector3Stamped(), t)
            v.vector.y, v.vector.z = thy, thz
            writer.write(index['imu_rotation'], stamp, serialize_message(v))
        if k:
            event(end, kind='hold', value=f1, record=0.5)
        else:
            event(end, kind='capture_reference')
    event(t, kind='release')
    writer.close()
    return path
