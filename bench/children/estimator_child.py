"""Processes of the estimator benchmark: the force feed, and the bare relay beside the node.

``feed SECONDS RATE``: publishes a grasp force of 30 N and an F1 of 5 N (WrenchStamped,
stamped when published) on /bench/grasp and /bench/push at RATE Hz, as two load cells would.
``relay SECONDS``: a bare rclpy node that takes each /bench/push sample and publishes a
PoseStamped with its stamp: the least any node between a force and a pose can do.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import PoseStamped, WrenchStamped
import rclpy
from rclpy.qos import qos_profile_sensor_data


def feed(seconds: float, rate: float) -> None:
    """Publish both forces at ``rate`` for ``seconds``."""
    rclpy.init()
    node = rclpy.create_node('bench_feed')
    grasp = node.create_publisher(WrenchStamped, '/bench/grasp', qos_profile_sensor_data)
    push = node.create_publisher(WrenchStamped, '/bench/push', qos_profile_sensor_data)
    grasp_msg, push_msg = WrenchStamped(), WrenchStamped()
    grasp_msg.wrench.force.x, push_msg.wrench.force.x = 30.0, 5.0
    period = 1.0 / rate
    deadline = time.monotonic() + seconds
    next_time = time.monotonic()
    while time.monotonic() < deadline:
        for msg, pub in ((grasp_msg, grasp), (push_msg, push)):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(),
                                                                    1_000_000_000)
            pub.publish(msg)
        next_time += period
        time.sleep(max(next_time - time.monotonic(), 0.0))
    node.destroy_node()
    rclpy.try_shutdown()


def relay(seconds: float) -> None:
    """Relay /bench/push to /bench_relay/pose, keeping the stamp, for ``seconds``."""
    rclpy.init()
    node = rclpy.create_node('bench_relay')
    pub = node.create_publisher(PoseStamped, '/bench_relay/pose', qos_profile_sensor_data)
    out = PoseStamped()

    def on_force(msg: WrenchStamped) -> None:
        out.header.stamp = msg.header.stamp
        out.pose.position.x = msg.wrench.force.x
        pub.publish(out)

    node.create_subscription(WrenchStamped, '/bench/push', on_force, qos_profile_sensor_data)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    if sys.argv[1] == 'feed':
        feed(float(sys.argv[2]), float(sys.argv[3]))
    else:
        relay(float(sys.argv[2]))
