"""Bare-rclpy twins of the suite's nodes, for bench_suite.py: the same topics at the same rates.

Each twin does what ROS itself costs for its node and nothing more: no device, no parsing, no
model. ``python suite_bare_child.py MODE SECONDS`` with MODE one of:

* ``imu_driver``: Imu on /bare/imu/data and /bare/imu/data_raw at 1 kHz;
* ``grasp_load_cell``, ``push_load_cell``: WrenchStamped force and raw at 80 Hz, stamped now;
* ``grasp_force_controller``, ``push_force_controller``: subscribes its cell's force and steps
  a 500 Hz loop in its own thread (SCHED_FIFO at the suite's priority where permitted, as the
  real loop asks), publishing JointState each step; prints the p99 loop period error of each
  500 steps, as the real controller reports it, with the wall time each began;
* ``stiffness_estimator``: each push-cell sample becomes a PoseStamped (stamp kept) and a
  TwistStamped; every 10th IMU sample a WrenchStamped;
* ``recorder``: a raw subscription to every /bare topic (what the recorder receives; it
  writes nothing); prints the IMU messages it received in each second of wall time.

The loops sleep to absolute deadlines, as the real nodes do, so no twin drifts or races.
"""

from __future__ import annotations

from collections.abc import Callable
import json
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState

from softgrip_ros.control.realtime import use_fifo_priority

SENSOR = qos_profile_sensor_data
LOOP_PRIORITY = 40   # config/force_controllers.yaml's loop_priority
TOPICS = {
    '/bare/imu/data': Imu, '/bare/imu/data_raw': Imu,
    '/bare/grasp/force': WrenchStamped, '/bare/grasp/raw': WrenchStamped,
    '/bare/push/force': WrenchStamped, '/bare/push/raw': WrenchStamped,
    '/bare/grasp_controller/state': JointState, '/bare/push_controller/state': JointState,
    '/bare/pose': PoseStamped, '/bare/displacement': TwistStamped,
    '/bare/inferred_force': WrenchStamped,
}


def stamp(msg: Imu | WrenchStamped | JointState) -> None:
    """Stamp a message now."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)


def paced(rate: float, seconds: float, step: Callable[[], None]) -> None:
    """Call ``step`` at ``rate`` Hz to absolute deadlines for ``seconds``."""
    period = 1.0 / rate
    end = time.monotonic() + seconds
    next_time = time.monotonic()
    while next_time < end:
        step()
        next_time += period
        time.sleep(max(next_time - time.monotonic(), 0.0))


def publish_paced(msg: Imu | WrenchStamped, publishers: list, rate: float,
                  seconds: float) -> None:
    """Stamp ``msg`` and publish it on every publisher at ``rate`` Hz for ``seconds``."""
    def step() -> None:
        stamp(msg)
        for publisher in publishers:
            publisher.publish(msg)
    paced(rate, seconds, step)


def spin_for(node: Node, seconds: float) -> None:
    """Spin ``node`` until ``seconds`` have passed."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)


def imu_driver(seconds: float) -> None:
    """Publish two Imu topics at 1 kHz."""
    node = rclpy.create_node('bare_imu_driver')
    pubs = [node.create_publisher(Imu, t, SENSOR) for t in ('/bare/imu/data',
                                                            '/bare/imu/data_raw')]
    msg = Imu()
    msg.orientation.w = 1.0
    publish_paced(msg, pubs, 1000.0, seconds)


def load_cell(which: str, seconds: float) -> None:
    """Publish force and raw at 80 Hz."""
    node = rclpy.create_node(f'bare_{which}_load_cell')
    pubs = [node.create_publisher(WrenchStamped, f'/bare/{which}/{t}', SENSOR)
            for t in ('force', 'raw')]
    msg = WrenchStamped()
    msg.wrench.force.x = 30.0 if which == 'grasp' else 5.0
    publish_paced(msg, pubs, 80.0, seconds)


def force_controller(which: str, seconds: float) -> None:
    """Step a 500 Hz loop in a thread beside a spun subscription to its cell's force."""
    node = rclpy.create_node(f'bare_{which}_force_controller')
    pub = node.create_publisher(JointState, f'/bare/{which}_controller/state', SENSOR)
    latest = {'force': 0.0}
    node.create_subscription(WrenchStamped, f'/bare/{which}/force',
                             lambda m: latest.update(force=m.wrench.force.x), SENSOR)
    errors: list[tuple[int, float]] = []   # (wall ns, |period - T| s)
    refused: list[str] = []
    stop = threading.Event()

    def loop() -> None:
        refused.append(use_fifo_priority(LOOP_PRIORITY))
        period = 0.002
        next_tick = time.monotonic() + period
        msg = JointState(name=['setpoint', 'measured', 'command'])
        while not stop.is_set():
            time.sleep(max(next_tick - time.monotonic(), 0.0))
            now = time.monotonic()
            errors.append((time.time_ns(), abs(now - next_tick)))
            next_tick += period
            if now - next_tick > period:
                next_tick = now + period
            stamp(msg)
            msg.position = [30.0, latest['force'], 0.1]
            pub.publish(msg)
    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    spin_for(node, seconds)
    stop.set()
    thread.join(timeout=5)
    windows = [[errors[i][0], float(np.percentile([e for _, e in errors[i:i + 500]], 99)) * 1e3]
               for i in range(0, len(errors) - 499, 500)]
    print(json.dumps({'period_error_p99_ms_per_second': windows,
                      'loop_priority': 0 if refused[:1] != [''] else LOOP_PRIORITY}),
          flush=True)


def stiffness_estimator(seconds: float) -> None:
    """Publish a pose and a screw per F1 sample, a force per tenth IMU sample."""
    node = rclpy.create_node('bare_stiffness_estimator')
    pose_pub = node.create_publisher(PoseStamped, '/bare/pose', SENSOR)
    screw_pub = node.create_publisher(TwistStamped, '/bare/displacement', SENSOR)
    force_pub = node.create_publisher(WrenchStamped, '/bare/inferred_force', SENSOR)
    pose, screw, force = PoseStamped(), TwistStamped(), WrenchStamped()
    count = {'imu': 0}

    def on_push(msg: WrenchStamped) -> None:
        pose.header.stamp = screw.header.stamp = msg.header.stamp
        pose.pose.position.x = screw.twist.linear.x = msg.wrench.force.x * 1e-5
        pose_pub.publish(pose)
        screw_pub.publish(screw)

    def on_imu(msg: Imu) -> None:
        count['imu'] += 1
        if count['imu'] % 10 == 0:
            force.header.stamp = msg.header.stamp
            force_pub.publish(force)
    node.create_subscription(WrenchStamped, '/bare/push/force', on_push, SENSOR)
    node.create_subscription(Imu, '/bare/imu/data', on_imu, SENSOR)
    spin_for(node, seconds)


def recorder(seconds: float) -> None:
    """Count every /bare topic, raw."""
    node = rclpy.create_node('bare_recorder')
    counts = dict.fromkeys(TOPICS, 0)
    imu_seconds: dict[int, int] = {}   # whole seconds of wall time: IMU messages received

    def on_message(topic: str) -> None:
        counts[topic] += 1
        if topic == '/bare/imu/data':
            second = time.time_ns() // 1_000_000_000
            imu_seconds[second] = imu_seconds.get(second, 0) + 1
    for topic, kind in TOPICS.items():
        node.create_subscription(kind, topic, lambda _, t=topic: on_message(t), SENSOR,
                                 raw=True)
    spin_for(node, seconds)
    print(json.dumps({'messages': counts, 'imu_seconds': imu_seconds}), flush=True)


def main() -> None:
    """Run one twin."""
    mode, seconds = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    try:
        if mode in ('grasp_load_cell', 'push_load_cell'):
            load_cell(mode.split('_')[0], seconds)
        elif mode in ('grasp_force_controller', 'push_force_controller'):
            force_controller(mode.split('_')[0], seconds)
        else:
            {'imu_driver': imu_driver, 'stiffness_estimator': stiffness_estimator,
             'recorder': recorder}[mode](seconds)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
