"""`make demo` beside a busy core: attempts, trips, IMU gaps and the host's steal.

Each run keeps one core busy with a plain busy loop at normal priority (``python3 -c 'while
True: pass'``, as a compile or a browser tab would), runs protocol 4.1 on the fake rig exactly
as `make demo` does, and reads its bag back:

* **attempts**: a configuration that needed a second attempt was cut short by a trip; each
  failed attempt's reason is kept.
* **trips explained by steal**: a trip whose controller said that the host took time from one of
  this virtual machine's CPUs meanwhile (docs/FORCE_CONTROL.md). The trip was right, since the
  data was as stale as the loop found it, but no change to the suite could have prevented it.
* **IMU gaps**: the longest time between two /imu/data messages the recorder received, during
  the grasp (from set_grasp to release).
* **steal**: the most any one CPU lost to the host during the run, from /proc/stat.

No baseline: the goal is the issue's own, every run on its first attempt.
"""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import common

from softgrip_ros.control.realtime import read_steal

RUNS = 3
BUSY = 'while True: pass'


def grasp_gap_ms(bag: Path) -> float | None:
    """Return the longest gap (ms) between /imu/data receipts while the cube was grasped."""
    from softgrip_ros.trials.bag import read_bag
    from softgrip_ros.trials.report import load_trial

    events = load_trial(bag).events
    start = next((e['time'] for e in events if e.get('kind') == 'set_grasp'), None)
    end = next((e['time'] for e in reversed(events) if e.get('kind') == 'release'), None)
    if start is None or end is None:
        return None
    reader = read_bag(bag)
    try:
        connections = [c for c in reader.connections if c.topic == '/imu/data']
        received = [t * 1e-9 for _, t, _ in reader.messages(connections=connections)
                    if start <= t * 1e-9 <= end]
    finally:
        reader.close()
    gaps = [b - a for a, b in zip(received, received[1:])]
    return max(gaps) * 1e3 if gaps else None


def failed_attempts(bag: Path) -> list[str]:
    """Return the reasons of the attempts the trial in ``bag`` lost."""
    from softgrip_ros.trials.report import load_trial

    return [str(e.get('reason', '')) for e in load_trial(bag).events
            if e.get('kind') == 'attempt_failed']


def node_errors(logs: Path, most: int = 6) -> list[str]:
    """Return the nodes' error lines in a trial's logs (why a link was lost, what faulted)."""
    lines = []
    for log in sorted(logs.rglob('*.log')):
        for line in log.read_text(errors='replace').splitlines():
            if '[ERROR]' in line or 'link lost' in line:
                lines.append(f'{log.stem}: {line.split("]: ", 1)[-1]}')
    return lines[:most]


def one_run(out: Path, env: dict[str, str]) -> dict:
    """Run the 4.1 trial beside a busy loop; return what it cost."""
    steal_before = read_steal()
    busy = subprocess.Popen([sys.executable, '-c', BUSY])
    started = time.monotonic()
    try:
        trial = subprocess.run(
            [sys.executable, '-m', 'softgrip_ros.cli', 'trial', 'run', '4.1', '--fake',
             '--out', str(out)], env=env, capture_output=True, text=True, timeout=900)
    finally:
        busy.kill()
        busy.wait()
    wall = time.monotonic() - started
    steal_after = read_steal()
    steal_ms = (max(b - a for a, b in zip(steal_before, steal_after)) * 1e3
                if steal_before and steal_after else None)
    bag = out / 'bag'
    reasons = failed_attempts(bag) if bag.exists() else []
    return {'returncode': trial.returncode, 'wall_s': wall,
            'failed_attempts': reasons,
            'explained_by_steal': sum('(steal)' in r for r in reasons),
            'imu_gap_ms': grasp_gap_ms(bag) if trial.returncode == 0 else None,
            'steal_ms': steal_ms,
            'node_errors': node_errors(out / 'logs') if reasons else [],
            'stderr_tail': trial.stderr.strip().splitlines()[-2:]}


def run(runs: int = RUNS) -> dict:
    """Run the trial ``runs`` times beside a busy loop; return every run's figures."""
    env = common.local_ros('57')
    results = []
    with tempfile.TemporaryDirectory(prefix='bench_busy_') as tmp:
        for index in range(runs):
            results.append(one_run(Path(tmp) / f'trial{index}', env))
            print(f'run {index + 1}/{runs}: {json.dumps(results[-1])}', flush=True)
    return {'runs': results}


def rows(r: dict) -> list:
    """Return this benchmark's table rows."""
    from table import Row

    runs = r['runs']
    completed = [x for x in runs if x['returncode'] == 0]
    first = sum(x['returncode'] == 0 and not x['failed_attempts'] for x in runs)
    trips = sum(len(x['failed_attempts']) for x in runs)
    gaps = [x['imu_gap_ms'] for x in completed if x['imu_gap_ms'] is not None]
    steal = [x['steal_ms'] for x in runs if x['steal_ms'] is not None]
    return [
        Row(20, 'protocol 4.1 beside a busy core: runs on their first attempt', 'runs', first,
            None, '', ('>=', float(len(runs)))),
        Row(20, 'protocol 4.1 beside a busy core: runs completed', 'runs', len(completed)),
        Row(20, 'protocol 4.1 beside a busy core: attempts lost to trips', 'attempts', trips),
        Row(20, "of those, trips the host's steal explains", 'attempts',
            sum(x['explained_by_steal'] for x in runs)),
        Row(20, 'protocol 4.1 beside a busy core: longest IMU gap at the recorder, worst run',
            'ms', max(gaps) if gaps else None),
        Row(20, 'host steal of one CPU during a run, worst run', 'ms',
            max(steal) if steal else None),
    ]


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its rows; write JSON when asked."""
    from table import text_table

    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=RUNS, help=f'trials (default {RUNS})')
    args = parser.parse_args(argv)
    r = run(args.runs)
    print(text_table(rows(r)))
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
