"""The processes of bench_load_cell.py: the fake rig, the load_cell node, a bare publisher.

``rig <run_dir> <seconds>``: the fake rig in real time, its ports served every 1 ms (a USB
host's polling interval), so the emulated link adds what real USB adds, not the default 4 ms.
``node <port> <seconds>``: LoadCellNode on that port, spun as ``ros2 run`` spins it.
``bare <port> <seconds>``: the least a publisher of the same messages can do: read the port,
parse frames, stamp them from the device clock as the node does, publish a WrenchStamped each.
"""

from __future__ import annotations

from pathlib import Path
import sys
import threading
import time

from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data

from softgrip_ros import conversions
from softgrip_ros.devices import protocol
from softgrip_ros.devices.clock import DeviceClockMapper
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.model.rig import load_rig
from softgrip_ros.resources import config_file
from softgrip_ros.sim.fake_rig import FakeRig


def run_rig(run_dir: str, seconds: float) -> None:
    """Serve the fake rig's ports for ``seconds``."""
    rig = FakeRig(load_rig(config_file('rig.yaml')), run_dir=Path(run_dir), wake_period=0.001)
    stop = threading.Event()
    threading.Timer(seconds, stop.set).start()
    try:
        rig.run_realtime(stop)
    finally:
        rig.close()


def run_node(port: str, seconds: float) -> None:
    """Run the load_cell node on ``port`` for ``seconds``."""
    from softgrip_ros.nodes.load_cell import LoadCellNode

    rclpy.init()
    node = LoadCellNode(parameter_overrides=[
        Parameter('port', value=port), Parameter('offset', value=-35000.0),
        Parameter('scale', value=20000.0)])
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


def run_bare(port: str, seconds: float) -> None:
    """Publish each frame of ``port`` as a WrenchStamped, with nothing else around it."""
    rclpy.init()
    node = rclpy.create_node('bare_load_cell')
    publisher = node.create_publisher(WrenchStamped, 'bare_load_cell/force',
                                      qos_profile_sensor_data)
    serial = SerialPort(port, 460800, timeout=0.05)
    parser, clock = protocol.BinaryParser(), DeviceClockMapper()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = serial.read(512)
        arrival = time.time_ns()
        for frame in parser.feed(data):
            if isinstance(frame.message, protocol.LoadCellRaw):
                stamp = clock.stamp(arrival, frame.device_time_us)
                force = (frame.message.counts[0] + 35000.0) / 20000.0
                publisher.publish(conversions.wrench_stamped((force, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                             stamp, 'load_cell'))
    serial.close()
    node.destroy_node()
    rclpy.try_shutdown()


def main(argv: list[str]) -> int:
    """Dispatch on the mode in ``argv[0]``."""
    mode, target, seconds = argv[0], argv[1], float(argv[2])
    {'rig': run_rig, 'node': run_node, 'bare': run_bare}[mode](target, seconds)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
