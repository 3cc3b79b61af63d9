"""Benchmark of the load_cell node: sample-to-subscriber latency beside a bare publisher's.

The fake rig runs in one process (ports served every 1 ms, as USB polls); the load_cell node
reads the grasp cell in a second; a bare publisher (bench/children/load_cell_child.py: read,
parse, stamp from the device clock, publish) reads the push cell in a third, at the same 80
samples/s.
This process subscribes to both over Fast DDS and takes, for every message, its receipt time
less its stamp: the time from the HX711's conversion to a subscriber in another process. Both
see the same emulated link, so the difference is what the node adds (goal: p99 within 2 ms of
the bare publisher's).
"""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import tempfile
import time

import common
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from table import Row

TARGET_EXTRA_P99_MS = 2.0
CHILD = common.child('load_cell_child.py')


def run(seconds: float) -> dict:
    """Run the three processes for ``seconds`` of measurement and return the latencies."""
    env = common.local_ros('92')
    listener = common.LatencyListener()
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    listener.add('node', WrenchStamped, 'load_cell/force', qos)
    listener.add('bare', WrenchStamped, 'bare_load_cell/force', qos)
    warm_up = 3.0  # discovery, and the clock mappers' first envelope buckets
    with tempfile.TemporaryDirectory() as run_dir:
        processes = [subprocess.Popen([sys.executable, CHILD, 'rig', run_dir,
                                       str(seconds + warm_up + 4.0)], env=env)]
        deadline = time.monotonic() + 10.0
        while not (Path(run_dir) / 'load_cell_push').exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        for mode, port in (('node', 'load_cell_grasp'), ('bare', 'load_cell_push')):
            processes.append(subprocess.Popen(
                [sys.executable, CHILD, mode, str(Path(run_dir) / port),
                 str(seconds + warm_up + 2.0)], env=env))
        try:
            time.sleep(warm_up)
            listener.measuring.set()
            time.sleep(seconds)
            listener.measuring.clear()
        finally:
            for process in processes:
                process.wait(timeout=60)
    out = {}
    for name, values in listener.close().items():
        out[name] = {'p50_ms': float(np.percentile(values, 50)),
                     'p99_ms': float(np.percentile(values, 99)), 'samples': len(values)}
    extra = out['node']['p99_ms'] - out['bare']['p99_ms']
    out['extra_p99_ms'] = extra
    out['target_extra_p99_ms'] = TARGET_EXTRA_P99_MS
    out['meets_target'] = bool(extra <= TARGET_EXTRA_P99_MS)
    return out


def rows(r: dict) -> list[Row]:
    """Return the summary table's row: sample-to-subscriber latency above a bare publisher's."""
    return [Row(7, 'load cell sample to a subscriber, p99', 'ms', r['node']['p99_ms'],
                r['bare']['p99_ms'], 'bare publisher', ('extra<=', TARGET_EXTRA_P99_MS))]


def main(argv: list[str] | None = None) -> int:
    """Run the load-cell benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=15.0)
    args = parser.parse_args(argv)
    r = run(args.seconds)
    print('load_cell at 80 samples/s on the fake rig (ports served every 1 ms), received over '
          'Fast DDS in another process: conversion to receipt')
    for name, label in (('node', 'load_cell node'), ('bare', 'bare publisher')):
        print(f'{label:>15}: p50 {r[name]["p50_ms"]:.2f} ms, p99 {r[name]["p99_ms"]:.2f} ms '
              f'({r[name]["samples"]} samples)')
    print(f'node p99 above the bare publisher: {r["extra_p99_ms"]:.2f} ms; target <= '
          f'{TARGET_EXTRA_P99_MS:g} ms: {common.verdict(r["meets_target"])}')
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
