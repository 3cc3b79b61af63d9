"""Helpers of bench_dashboard.py, each its own process.

``drive SECONDS``: enable both force loops and hold a 20 N grasp and 3 N of F1, then disable.
``bare SECONDS``: the baseline, a plain rclpy node with a callback on every message of the
streams the dashboard shows, spun by an executor.
"""

from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

CONTROLLERS = {'grasp_force_controller': 20.0, 'push_force_controller': 3.0}


def drive(seconds: float) -> None:
    """Hold the grasp and F1 for ``seconds``; SIGINT ends it early, loops disabled."""
    # Python's own Ctrl-C, not rclpy's: the loops are disabled on the way out, over ROS.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_dashboard_drive')
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    setpoints = {n: node.create_publisher(Float64, f'/{n}/setpoint', reliable)
                 for n in CONTROLLERS}
    enable = {n: node.create_client(SetBool, f'/{n}/enable') for n in CONTROLLERS}
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()

    def call(name: str, on: bool) -> bool:
        if not enable[name].wait_for_service(timeout_sec=20.0):
            return False
        future = enable[name].call_async(SetBool.Request(data=on))
        deadline = time.monotonic() + 10
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        return future.done() and future.result().success

    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for name, force in CONTROLLERS.items():
                setpoints[name].publish(Float64(data=force))
                call(name, True)   # again after a trip, and harmless when running
            time.sleep(2.0)
    except KeyboardInterrupt:
        pass
    finally:
        for name in CONTROLLERS:
            setpoints[name].publish(Float64(data=0.0))
            call(name, False)
        executor.shutdown()
        rclpy.try_shutdown()


def bare(seconds: float) -> None:
    """Subscribe to the dashboard's streams with a callback each, for ``seconds``."""
    rclpy.init()
    node = rclpy.create_node('bench_dashboard_bare')
    received = [0]

    def count(_message) -> None:
        received[0] += 1

    for kind, topic in ((WrenchStamped, '/grasp_load_cell/force'),
                        (WrenchStamped, '/push_load_cell/force'), (Imu, '/imu/data'),
                        (TwistStamped, '/stiffness_estimator/displacement'),
                        (Vector3Stamped, '/stiffness_estimator/measured_rotation'),
                        (WrenchStamped, '/stiffness_estimator/inferred_external_force'),
                        (JointState, '/grasp_force_controller/state'),
                        (JointState, '/push_force_controller/state')):
        node.create_subscription(kind, topic, count, qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, '/diagnostics', count, 50)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    print(f'bare subscriber: {received[0]} messages')
    rclpy.try_shutdown()


if __name__ == '__main__':
    {'drive': drive, 'bare': bare}[sys.argv[1]](float(sys.argv[2]))
