"""A probe process for one side of a split suite (test/support/netns.py), run by path.

``python side_probe.py watch OUT``: on the rig's side, write what both force controllers do to
OUT as JSON lines: every fault, with the wall time it was received, and every fifth
``~/state`` and every one where the loop started or stopped running its law, with the time the
controller stamped it (setpoint, measured and command, N). The rig's computer and the
workstation here share one clock, so these times compare with the other side's.

``python side_probe.py estop OUT``: on the workstation's side, enable both controllers at
10 N and 2 N (given again, as the trial runner does), wait until both command a force, then
publish the e-stop (reliable, latched, as the dashboard does) and write its wall time to OUT;
a second later release it and disable both. Exit status 0 when all of it was done.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String
from std_srvs.srv import SetBool

CONTROLLERS = {'grasp_force_controller': 10.0, 'push_force_controller': 2.0}
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTOP = '/softgrip/estop'


def watch(out: Path) -> None:
    """Write the controllers' faults and states to ``out`` until interrupted."""
    node = rclpy.create_node('rig_side_probe')
    lock = threading.Lock()
    seen = {name: 0 for name in CONTROLLERS}
    was_running: dict[str, bool] = {}
    with open(out, 'w', buffering=1) as log:
        def write(record: dict) -> None:
            with lock:
                log.write(json.dumps({'t': time.time(), **record}) + '\n')

        def on_state(name: str, message: JointState) -> None:
            seen[name] += 1
            values = dict(zip(message.name, message.position))
            # A loop that did not run its law (disabled or tripped) reports no error.
            running = math.isfinite(values['error'])
            if seen[name] % 5 and was_running.get(name) == running:
                return
            was_running[name] = running
            stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
            write({'t': stamp, 'state': name, 'setpoint': values['setpoint'],
                   'measured': values['measured'], 'command': values['command'],
                   'running': running})

        for name in CONTROLLERS:
            node.create_subscription(JointState, f'/{name}/state',
                                     lambda m, n=name: on_state(n, m), qos_profile_sensor_data)
            node.create_subscription(String, f'/{name}/fault',
                                     lambda m, n=name: write({'fault': n, 'text': m.data}),
                                     LATCHED)
        write({'ready': True})
        try:
            rclpy.spin(node)
        except KeyboardInterrupt:
            pass


def _call(executor, client, data: bool, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if client.wait_for_service(timeout_sec=1.0):
            future = client.call_async(SetBool.Request(data=data))
            executor.spin_until_future_complete(future, timeout_sec=3.0)
            if future.done() and future.result().success:
                return True
        time.sleep(0.3)
    return False


def estop(out: Path) -> int:
    """Drive both controllers, send the e-stop, write when; see the module docstring."""
    node = rclpy.create_node('workstation_side_probe')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    setpoints = {name: node.create_publisher(Float64, f'/{name}/setpoint', 10)
                 for name in CONTROLLERS}
    enables = {name: node.create_client(SetBool, f'/{name}/enable') for name in CONTROLLERS}
    commands = {name: 0.0 for name in CONTROLLERS}
    for name in CONTROLLERS:
        node.create_subscription(
            JointState, f'/{name}/state',
            lambda m, n=name: commands.__setitem__(n, m.position[m.name.index('command')]),
            qos_profile_sensor_data)
    stop = node.create_publisher(Bool, ESTOP, LATCHED)
    stop.publish(Bool(data=False))
    # Enabled again while it does not push: on a loaded machine a loop can trip on a late
    # sample soon after its enable (a safety promise kept), which is not what this measures.
    deadline = time.monotonic() + 60.0
    tried = 0.0
    while not all(c > 0.5 for c in commands.values()):
        if time.monotonic() > deadline:
            print(f'the controllers did not push: {commands}', file=sys.stderr)
            return 1
        for name, newtons in CONTROLLERS.items():
            setpoints[name].publish(Float64(data=newtons))
        if time.monotonic() - tried > 2.0:
            tried = time.monotonic()
            for name, client in enables.items():
                if commands[name] <= 0.5 and not _call(executor, client, True, 20.0):
                    print(f'{name} could not be enabled', file=sys.stderr)
                    return 1
        executor.spin_once(timeout_sec=0.2)
    sent = time.time()
    stop.publish(Bool(data=True))
    out.write_text(json.dumps({'estop_sent': sent}))
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    stop.publish(Bool(data=False))
    released = all(_call(executor, client, False, 20.0) for client in enables.values())
    node.destroy_node()
    return 0 if released else 1


def main() -> int:
    """Run the mode named on the command line."""
    mode, out = sys.argv[1], Path(sys.argv[2])
    rclpy.init()
    try:
        if mode == 'watch':
            watch(out)
            return 0
        return estop(out)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
