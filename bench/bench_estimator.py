"""Benchmark of the stiffness_estimator node: update cost and force-to-pose latency.

Per update (in this process, the node's own callbacks called on prepared messages, timed one
by one): a forward update (an F1 sample in; pose and screw filled and published) and an inverse
update (an IMU sample in; inferred F1, two contact wrenches, the measured rotation and the
residual filled and published), beside a bare relay callback (one WrenchStamped copied into a
PoseStamped and published) timed the same way. Goal: p99 <= 50 us per update.

End to end (four processes): a feed publishes grasp force and F1 stamped at publication; the
estimator (started as `ros2 run` would) and a bare rclpy relay both turn each F1 sample into a
pose; this process takes receipt time less stamp for both. Goal: the estimator's p99 <= 3 ms.
"""

from __future__ import annotations

import subprocess
import sys
import time

import common
from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
from table import Row

TARGET_UPDATE_P99_US = 50.0
TARGET_LATENCY_P99_MS = 3.0
CHILD = common.child('estimator_child.py')


def percentiles(values: list[float]) -> dict:
    """Return p50, p99 and the count."""
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'samples': len(values)}


def update_cost(updates: int) -> dict:
    """Time the node's forward and inverse updates and a bare relay callback, in us."""
    from softgrip_ros.nodes.stiffness_estimator import StiffnessEstimatorNode

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = StiffnessEstimatorNode(context=context, cli_args=[
        '--ros-args', '-r', '__node:=bench_estimator', '-r', 'grasp_force:=/cost/grasp',
        '-r', 'external_force:=/cost/push', '-r', 'imu/data:=/cost/imu'])
    relay_pub = node.create_publisher(PoseStamped, '/cost/relay', qos_profile_sensor_data)
    relay_out = PoseStamped()

    def relay(data: bytes) -> None:
        # A bare relay node's subscription hands it a message: deserialising is its cost.
        msg = deserialize_message(data, WrenchStamped)
        relay_out.header.stamp = msg.header.stamp
        relay_out.pose.position.x = msg.wrench.force.x
        relay_pub.publish(relay_out)  # relay_pub is swapped per pass below

    def stamped(msg, ns: int) -> bytes:
        # The node's subscriptions are raw: what it is given is the CDR bytes DDS delivers.
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        return serialize_message(msg)

    grasp, push, imu = WrenchStamped(), WrenchStamped(), Imu()
    grasp.wrench.force.x, push.wrench.force.x = 30.0, 5.0
    node._on_grasp(stamped(grasp, time.time_ns()))
    imu.orientation.w = 1.0
    node._on_imu(stamped(imu, time.time_ns()))
    ok, why = node.core.capture_reference(time.time_ns())
    if not ok:
        raise RuntimeError(f'no reference: {why}')
    theta = [0.0, -0.005, 0.005]
    x, y, z, w = Rotation.from_rotvec(theta).as_quat()
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = x, y, z, w
    publishers = ('_pose_pub', '_screw_pub', '_force_pub', '_rotation_pub', '_residual_pub')
    real = {name: getattr(node, name) for name in publishers}
    real_contacts, real_relay = list(node._contact_pubs), relay_pub
    results = {}
    for publishing in (False, True):
        if not publishing:
            # The same calls with every publish a no-op: what the update and the message
            # conversion cost, apart from handing the bytes to rcl and DDS.
            for name in publishers:
                setattr(node, name, Discard())
            node._contact_pubs = [Discard() for _ in real_contacts]
            relay_pub = Discard()
        else:
            for name, publisher in real.items():
                setattr(node, name, publisher)
            node._contact_pubs, relay_pub = real_contacts, real_relay
        times = timed_pass(node, relay, stamped, (grasp, push, imu), updates)
        suffix = '' if publishing else '_no_publish'
        results.update({f'{name}{suffix}': percentiles(values)
                        for name, values in times.items()})
    published = dict(node.published)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    if (published['inferred_external_force'] < 2 * updates
            or published['predicted_pose'] < 2 * updates):
        raise RuntimeError(f'updates withheld during the benchmark: {published}')
    return results


class Discard:
    """A publisher that publishes nothing."""

    def publish(self, msg) -> None:
        """Drop the message."""


def timed_pass(node, relay, stamped, messages, updates: int) -> dict[str, list[float]]:
    """Time ``updates`` forward, inverse and relay calls one by one; return us each."""
    grasp, push, imu = messages
    times: dict[str, list[float]] = {'forward': [], 'inverse': [], 'relay': []}
    clock = time.perf_counter_ns
    batch = 500
    for start in range(0, updates, batch):
        # Serialised ahead of the timed calls, as DDS hands a raw subscription its bytes, and
        # stamped now, so that none is stale when its turn comes (500 take about 50 ms).
        node._on_grasp(stamped(grasp, time.time_ns()))
        now = time.time_ns()
        inputs = [(stamped(push, now + i), stamped(imu, now + i)) for i in range(batch)]
        for i, (push_data, imu_data) in enumerate(inputs, start):
            node._last_inverse_ns = 0  # always due: every inverse call is a full update
            t0 = clock()
            node.forward(push_data)
            t1 = clock()
            node.inverse(imu_data)
            t2 = clock()
            relay(push_data)
            t3 = clock()
            if i >= updates // 10:  # warm-up left out
                times['forward'].append((t1 - t0) / 1e3)
                times['inverse'].append((t2 - t1) / 1e3)
                times['relay'].append((t3 - t2) / 1e3)
    return times


def latency(seconds: float, rate: float) -> dict:
    """Run feed, estimator and relay for ``seconds`` and return force-to-pose latencies."""
    env = common.local_ros('93')
    listener = common.LatencyListener()
    listener.add('estimator', PoseStamped, '/stiffness_estimator/predicted_pose',
                 qos_profile_sensor_data)
    listener.add('relay', PoseStamped, '/bench_relay/pose', qos_profile_sensor_data)
    warm_up = 4.0
    total = seconds + warm_up + 2.0
    processes = [
        subprocess.Popen([sys.executable, '-m', 'softgrip_ros.nodes.stiffness_estimator',
                          '--ros-args', '-r', 'grasp_force:=/bench/grasp',
                          '-r', 'external_force:=/bench/push', '--log-level', 'warn'], env=env),
        subprocess.Popen([sys.executable, CHILD, 'relay', str(total + 2.0)], env=env),
        subprocess.Popen([sys.executable, CHILD, 'feed', str(total), str(rate)], env=env)]
    try:
        time.sleep(warm_up)
        listener.measuring.set()
        time.sleep(seconds)
        listener.measuring.clear()
        processes[2].wait(timeout=60)
        processes[1].wait(timeout=60)
    finally:
        processes[0].send_signal(2)
        processes[0].wait(timeout=30)
        for process in processes:
            if process.poll() is None:
                process.kill()
    return {name: percentiles(values) for name, values in listener.close().items()}


def rows(r: dict) -> list[Row]:
    """Return the summary rows: update cost and force-to-pose latency beside a bare relay."""
    u, lat = r['update_us'], r['latency_ms']
    return [Row(9, 'estimator forward update + conversion, p99', 'us',
                u['forward_no_publish']['p99'], u['relay_no_publish']['p99'],
                'bare relay callback', ('<=', TARGET_UPDATE_P99_US)),
            Row(9, 'estimator inverse update + conversion, p99', 'us',
                u['inverse_no_publish']['p99'], u['relay_no_publish']['p99'],
                'bare relay callback', ('<=', TARGET_UPDATE_P99_US)),
            Row(9, 'force stamp to pose at a subscriber, p99', 'ms', lat['estimator']['p99'],
                lat['relay']['p99'], 'bare relay node', ('<=', TARGET_LATENCY_P99_MS))]


def main(argv: list[str] | None = None) -> int:
    """Run the estimator benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--updates', type=int, default=20000)
    parser.add_argument('--seconds', type=float, default=15.0)
    parser.add_argument('--rate', type=float, default=200.0)
    args = parser.parse_args(argv)
    cost = update_cost(args.updates)
    lat = latency(args.seconds, args.rate)
    worst = max(cost['forward_no_publish']['p99'], cost['inverse_no_publish']['p99'])
    worst_published = max(cost['forward']['p99'], cost['inverse']['p99'])
    r = {'update_us': cost, 'latency_ms': lat,
         'update_p99_ratio_to_relay': worst / cost['relay_no_publish']['p99'],
         'published_update_p99_ratio_to_relay': worst_published / cost['relay']['p99'],
         'latency_p99_ratio_to_relay': lat['estimator']['p99'] / lat['relay']['p99'],
         'meets_update_target': bool(worst <= TARGET_UPDATE_P99_US),
         'meets_latency_target': bool(lat['estimator']['p99'] <= TARGET_LATENCY_P99_MS)}
    print('stiffness_estimator: one update (message in, model, messages out), without and '
          'with the publish calls')
    for name in ('forward', 'inverse', 'relay'):
        bare, full = cost[f'{name}_no_publish'], cost[name]
        label = 'bare relay' if name == 'relay' else f'{name} update'
        print(f'{label:>15}: p50 {bare["p50"]:.1f} us, p99 {bare["p99"]:.1f} us; publishing: '
              f'p50 {full["p50"]:.1f} us, p99 {full["p99"]:.1f} us ({full["samples"]} updates)')
    print(f'worst p99 / relay p99: {r["update_p99_ratio_to_relay"]:.2f} '
          f'({r["published_update_p99_ratio_to_relay"]:.2f} publishing); target p99 <= '
          f'{TARGET_UPDATE_P99_US:g} us (update and conversion): '
          f'{common.verdict(r["meets_update_target"])}')
    print(f'force sample stamp to pose at a subscriber in another process ({args.rate:g} Hz):')
    for name in ('estimator', 'relay'):
        c = lat[name]
        print(f'{name:>15}: p50 {c["p50"]:.2f} ms, p99 {c["p99"]:.2f} ms ({c["samples"]} poses)')
    print(f'estimator p99 / relay p99: {r["latency_p99_ratio_to_relay"]:.2f}; target p99 <= '
          f'{TARGET_LATENCY_P99_MS:g} ms: {common.verdict(r["meets_latency_target"])}')
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
