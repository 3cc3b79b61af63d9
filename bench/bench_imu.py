"""Benchmark of the IMU driver at 1 kHz on the simulated MPU6050, against a bare rclpy publisher.

Each side runs in its own process (bench/children/imu_child.py) for the same time,
alternately, in the same run; this process subscribes to imu/data_raw over Fast DDS as a user
would. Reported:

* samples published / samples the chip produced (goal >= 99.5 %);
* the stamp error of each received sample against the time the chip took it (matched by the
  sample's own values), p50 and p99 (the chip's period is 1 ms);
* processor time per 1000 samples of the driver and of a bare publisher of the same Imu messages
  at the same rate, both advancing the same simulated chip, and their ratio (goal <= 1.5x).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import common
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from table import Row

TARGET_PUBLISHED = 0.995
TARGET_RATIO = 1.5
ACCEL_LSB = 9.80665 / 16384.0
GYRO_LSB = math.radians(1.0) / 131.0


def run_child(mode: str, seconds: float, env: dict[str, str]) -> tuple[dict, list]:
    """Run one side; return its report and the (stamp, counts) of the messages received."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_listener', context=context)
    received: list[tuple[int, tuple]] = []

    def on_imu(msg: Imu) -> None:
        a, w = msg.linear_acceleration, msg.angular_velocity
        received.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                         tuple(round(v / ACCEL_LSB) for v in (a.x, a.y, a.z))
                         + tuple(round(v / GYRO_LSB) for v in (w.x, w.y, w.z))))
    node.create_subscription(Imu, 'imu/data_raw', on_imu,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        result = subprocess.run(
            [sys.executable, common.child('imu_child.py'), mode, str(seconds)],
            env=env, capture_output=True, text=True, timeout=seconds + 60)
    finally:
        executor.shutdown()
        spinner.join(timeout=5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if result.returncode != 0:
        raise RuntimeError(f'{mode} side failed: {result.stderr.strip()[-500:]}')
    return json.loads(result.stdout.strip().splitlines()[-1]), received


def stamp_errors(report: dict, received: list) -> np.ndarray:
    """Return |stamp - true sample time| (ns) of the received samples inside the window."""
    truth = {tuple(c[:3] + c[4:]): ns for ns, c in report['truth']}
    low, high = report['window_ns']
    return np.array([abs(stamp - truth[key]) for stamp, key in received
                     if key in truth and low <= truth[key] <= high], dtype=float)


def run(repetitions: int, seconds: float) -> dict:
    """Measure both sides ``repetitions`` times each, alternately."""
    env = common.local_ros('91')
    cost = {'bare': [], 'driver': []}
    shares, errors, matched = [], [], []
    for _ in range(repetitions):
        for mode in ('bare', 'driver'):
            report, received = run_child(mode, seconds, env)
            cost[mode].append(report['cpu_s'] / (report['published'] / 1000.0))
            if mode == 'driver':
                shares.append(report['published'] / report['produced'])
                e = stamp_errors(report, received)
                matched.append(len(e) / max(report['published'], 1))
                errors.append(e)
    all_errors = np.concatenate(errors)
    ratios = [d / b for d, b in zip(cost['driver'], cost['bare'])]
    p = np.percentile
    return {
        'published_over_produced': {'min': float(min(shares)), 'p50': float(p(shares, 50)),
                                    'target': TARGET_PUBLISHED,
                                    'meets_target': bool(min(shares) >= TARGET_PUBLISHED)},
        'stamp_error_us': {'p50': float(p(all_errors, 50) / 1e3),
                           'p99': float(p(all_errors, 99) / 1e3),
                           'samples': int(len(all_errors)),
                           'received_share': float(np.median(matched))},
        'cpu_ms_per_1000_samples': {
            'driver_p50': float(p(cost['driver'], 50) * 1e3),
            'bare_p50': float(p(cost['bare'], 50) * 1e3),
            'ratio_p50': float(p(ratios, 50)), 'ratio_max': float(max(ratios)),
            'target_ratio': TARGET_RATIO, 'meets_target': bool(max(ratios) <= TARGET_RATIO)},
    }


def rows(r: dict) -> list[Row]:
    """Return the summary table's rows: delivery, stamps, and CPU against a bare publisher."""
    cpu = r['cpu_ms_per_1000_samples']
    return [Row(6, 'IMU published / produced at 1 kHz, worst run', 'share',
                r['published_over_produced']['min'], None, '', ('>=', TARGET_PUBLISHED)),
            Row(6, 'IMU stamp error against sample time, p99', 'us',
                r['stamp_error_us']['p99'], None, '', ('<=', 1000.0)),
            # Judged as the benchmark itself judges it: the worst of the paired runs.
            Row(6, "IMU driver CPU over a bare publisher's, worst paired run", 'x',
                cpu['ratio_max'], None, '', ('<=', TARGET_RATIO))]


def main(argv: list[str] | None = None) -> int:
    """Run the IMU benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--repetitions', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=5.0)
    args = parser.parse_args(argv)
    r = run(args.repetitions, args.seconds)
    share, stamps, cpu = (r['published_over_produced'], r['stamp_error_us'],
                          r['cpu_ms_per_1000_samples'])
    print('imu_driver at 1 kHz on the simulated MPU6050 (FIFO), subscribed over Fast DDS')
    print(f'published / produced: {100 * share["min"]:.2f} % (worst run); target >= '
          f'{100 * TARGET_PUBLISHED:.1f} %: {common.verdict(share["meets_target"])}')
    print(f'stamp error: p50 {stamps["p50"]:.0f} us, p99 {stamps["p99"]:.0f} us '
          f'(period 1000 us; {stamps["samples"]} samples matched)')
    print(f'processor per 1000 samples: driver {cpu["driver_p50"]:.0f} ms, bare publisher '
          f'{cpu["bare_p50"]:.0f} ms (p50); ratio {cpu["ratio_p50"]:.2f}x p50, '
          f'{cpu["ratio_max"]:.2f}x worst; target <= {TARGET_RATIO}x: '
          f'{common.verdict(cpu["meets_target"])}')
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
