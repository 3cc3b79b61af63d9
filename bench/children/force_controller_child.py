"""The processes of bench_force_controller.py.

``sensor <seconds>``: publishes WrenchStamped on /bench_cell/force at 80 Hz, stamped now, as a
load-cell node does. ``controller <seconds>``: the force_controller node, running, on a motor
pty whose device end this process drains; prints its loop-period errors and sample-to-command
latencies. ``timer <seconds>``: a bare rclpy node with a 500 Hz timer; prints its period errors.
"""

from __future__ import annotations

import json
from pathlib import Path
import sys
import tempfile
import threading
import time

from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from softgrip_ros import conversions

PERIOD = 0.002


def run_sensor(seconds: float) -> dict:
    """Publish force samples for ``seconds``."""
    node = rclpy.create_node('bench_cell')
    publisher = node.create_publisher(WrenchStamped, '/bench_cell/force',
                                      qos_profile_sensor_data)
    end = time.monotonic() + seconds
    next_sample = time.monotonic()
    while time.monotonic() < end:
        publisher.publish(conversions.wrench_stamped((5.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                     time.time_ns(), 'cell'))
        next_sample += 1.0 / 80.0
        time.sleep(max(next_sample - time.monotonic(), 0.0))
    node.destroy_node()
    return {}


def run_controller(seconds: float) -> dict:
    """Run the controller enabled for ``seconds``; return its loop figures."""
    from softgrip_ros.nodes.force_controller import ForceControllerNode
    from softgrip_ros.sim.pty import PtyPort

    with tempfile.TemporaryDirectory() as run_dir:
        motor = PtyPort(Path(run_dir), 'motor')
        stop = threading.Event()

        def drain() -> None:
            while not stop.is_set():
                if not motor.read(65536):
                    stop.wait(0.001)
        threading.Thread(target=drain, daemon=True).start()
        node = ForceControllerNode(parameter_overrides=[
            Parameter('motor_port', value=str(motor.path)),
            Parameter('force_topic', value='/bench_cell/force'),
            Parameter('setpoint', value=5.0), Parameter('stale_timeout', value=0.5)])
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        deadline = time.monotonic() + 20.0
        while not (node._sample and node.link.state.value == 'connected'):
            if time.monotonic() > deadline:
                raise RuntimeError('no force samples reached the controller')
            time.sleep(0.05)
        with node._lock:
            node.loop.enable()
        time.sleep(1.0)
        node.period_errors.clear()
        node.latencies.clear()
        time.sleep(seconds)
        result = {'period_errors': list(node.period_errors), 'latencies': list(node.latencies),
                  'state': node.loop.state.value, 'fault': node.loop.fault}
        executor.shutdown()
        spinner.join(timeout=5)
        node.destroy_node()
        stop.set()
        motor.close()
    return result


def run_timer(seconds: float) -> dict:
    """Run a bare 500 Hz rclpy timer for ``seconds``; return its period errors."""
    node = rclpy.create_node('bench_timer')
    ticks: list[float] = []
    node.create_timer(PERIOD, lambda: ticks.append(time.monotonic()))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    node.destroy_node()
    ticks = ticks[500:]  # the first second: warming up, as the controller's
    return {'period_errors': [abs(b - a - PERIOD) for a, b in zip(ticks, ticks[1:])]}


def main(argv: list[str]) -> int:
    """Run the mode in ``argv[0]`` for ``argv[1]`` seconds and print its JSON."""
    rclpy.init()
    result = {'sensor': run_sensor, 'controller': run_controller,
              'timer': run_timer}[argv[0]](float(argv[1]))
    rclpy.try_shutdown()
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
