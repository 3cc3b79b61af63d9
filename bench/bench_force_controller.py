"""Benchmark of the force controller at 500 Hz: loop-period jitter and sample-to-command latency.

A sensor process publishes force at 80 Hz, as a load-cell node does; the controller runs
enabled in another process on a motor pty (its device end drained there). Reported:
p99 |loop period - T| of the controller's timed steps, and p99 of the time from a force
sample's receipt to the command bytes being written; beside them, the p99 period error of a
bare rclpy node with a 500 Hz timer, run right after in the same way.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import common
import numpy as np
from table import Row

TARGET_JITTER_MS = 0.5
TARGET_LATENCY_MS = 1.0
CHILD = common.child('force_controller_child.py')


def child(mode: str, seconds: float, env: dict[str, str]) -> subprocess.Popen:
    """Start one side."""
    return subprocess.Popen([sys.executable, CHILD, mode, str(seconds)], env=env,
                            stdout=subprocess.PIPE, text=True)


def result_of(process: subprocess.Popen, timeout: float) -> dict:
    """Wait for a side and return its JSON."""
    out, _ = process.communicate(timeout=timeout)
    if process.returncode != 0:
        raise RuntimeError(f'a benchmark process failed ({process.returncode})')
    return json.loads(out.strip().splitlines()[-1])


def run(seconds: float) -> dict:
    """Measure both, one after the other, with the sensor running throughout."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', '95')
    sensor = child('sensor', 2 * seconds + 15.0, env)
    try:
        controller = result_of(child('controller', seconds, env), seconds + 60)
        timer = result_of(child('timer', seconds, env), seconds + 60)
    finally:
        sensor.kill()
        sensor.wait()
    if controller['state'] != 'running':
        raise RuntimeError(f'the controller tripped during the run: {controller["fault"]}')
    p = np.percentile
    jitter = float(p(controller['period_errors'], 99) * 1e3)
    latency = float(p(controller['latencies'], 99) * 1e3)
    return {
        'period_error_p99_ms': jitter, 'period_error_p50_ms':
            float(p(controller['period_errors'], 50) * 1e3),
        'bare_timer_period_error_p99_ms': float(p(timer['period_errors'], 99) * 1e3),
        'bare_timer_period_error_p50_ms': float(p(timer['period_errors'], 50) * 1e3),
        'sample_to_command_p99_ms': latency,
        'sample_to_command_p50_ms': float(p(controller['latencies'], 50) * 1e3),
        'steps': len(controller['period_errors']), 'samples': len(controller['latencies']),
        'meets_jitter_target': bool(jitter <= TARGET_JITTER_MS),
        'meets_latency_target': bool(latency <= TARGET_LATENCY_MS),
    }


def rows(r: dict) -> list[Row]:
    """Return the summary rows: loop jitter beside a bare timer's, and sample to command."""
    return [Row(8, 'force loop period error at 500 Hz, p99', 'ms', r['period_error_p99_ms'],
                r['bare_timer_period_error_p99_ms'], 'bare 500 Hz timer',
                ('<=', TARGET_JITTER_MS)),
            Row(8, 'force sample received to command written, p99', 'ms',
                r['sample_to_command_p99_ms'], None, '', ('<=', TARGET_LATENCY_MS))]


def main(argv: list[str] | None = None) -> int:
    """Run the force-controller benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    args = parser.parse_args(argv)
    r = run(args.seconds)
    print('force_controller at 500 Hz, force at 80 Hz over Fast DDS, commands to a pty')
    print(f'loop period error: p50 {r["period_error_p50_ms"]:.3f} ms, p99 '
          f'{r["period_error_p99_ms"]:.3f} ms ({r["steps"]} steps); target <= '
          f'{TARGET_JITTER_MS} ms: {common.verdict(r["meets_jitter_target"])}')
    print(f'bare rclpy 500 Hz timer, same machine, same run: p50 '
          f'{r["bare_timer_period_error_p50_ms"]:.3f} ms, p99 '
          f'{r["bare_timer_period_error_p99_ms"]:.3f} ms')
    print(f'sample received to command written: p50 {r["sample_to_command_p50_ms"]:.3f} ms, '
          f'p99 {r["sample_to_command_p99_ms"]:.3f} ms ({r["samples"]} samples); target <= '
          f'{TARGET_LATENCY_MS} ms: {common.verdict(r["meets_latency_target"])}')
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
