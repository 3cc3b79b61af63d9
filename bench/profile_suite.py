"""Where the suite's CPU goes: per node and per thread, during protocol 4.1 as `make demo` runs it.

``.venv/bin/python bench/profile_suite.py`` runs the trial on the fake rig and, from the
trial's set_grasp event on, takes every thread's CPU time of every node from
``/proc/<pid>/task/*/stat`` over ``--seconds`` (default 10). It prints one line per node, its
threads by their kernel names (``loop``, ``events``, ``acks``, ``serial``, ``recorder``,
``runner``, ``rig``: the project names the threads that run all along,
softgrip_ros/threads.py; ``dds.*`` are Fast DDS's own, ``python`` the main thread or an
executor's C++ timer thread). A thread that starts during the window counts from its start.

``--py-spy NODE`` also samples that node's Python stacks over the same window with py-spy (a
separate tool, ``pip install py-spy``; it needs ptrace, so root or
``kernel.yama.ptrace_scope=0``) and prints the functions with the most samples of their own:
per callback, where the per-thread figures show per thread. It samples one node per run, as
py-spy itself takes CPU.

Not a benchmark with goals: a tool to rerun before and after a change. The figures move with
the host by 20 % and more between runs minutes apart (docs/BENCH.md).
"""

from __future__ import annotations

import argparse
from collections import Counter
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

import common

TICK = os.sysconf('SC_CLK_TCK')


def thread_times(pid: int) -> dict[tuple[int, str], float]:
    """Return {(thread id, kernel name): CPU seconds so far} of one process."""
    times = {}
    try:
        threads = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return times
    for tid in threads:
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as f:
                fields = f.read().rsplit(')', 1)[1].split()
            with open(f'/proc/{pid}/task/{tid}/comm') as f:
                name = f.read().strip()
        except (OSError, IndexError):
            continue  # ended meanwhile
        times[(int(tid), name)] = (int(fields[11]) + int(fields[12])) / TICK
    return times


def profile(processes: dict[str, int], seconds: float) -> dict[str, dict[str, float]]:
    """Return {node: {thread name: cores}} over ``seconds`` from now."""
    before = {name: thread_times(pid) for name, pid in processes.items()}
    time.sleep(seconds)
    cores: dict[str, dict[str, float]] = {}
    for name, pid in processes.items():
        per_thread: Counter = Counter()
        for key, spent in thread_times(pid).items():
            per_thread[key[1]] += (spent - before[name].get(key, 0.0)) / seconds
        cores[name] = dict(per_thread.most_common())
    return cores


def start_py_spy(pid: int, seconds: float, raw: Path) -> subprocess.Popen:
    """Start py-spy sampling ``pid`` for ``seconds`` into ``raw`` (its raw stack format)."""
    return subprocess.Popen(
        ['py-spy', 'record', '--pid', str(pid), '--duration', str(round(seconds)), '--rate',
         '200', '--format', 'raw', '--output', str(raw), '--nonblocking'],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def own_samples(raw: Path, lines: int = 15) -> list[str]:
    """Return py-spy's functions by the share of samples they were on top of the stack."""
    own: Counter = Counter()
    if raw.exists():
        for line in raw.read_text().splitlines():
            stack, _, count = line.rpartition(' ')
            if stack and count.isdigit():
                own[stack.split(';')[-1]] += int(count)
    total = sum(own.values()) or 1
    return [f'{count / total:6.1%}  {frame}' for frame, count in own.most_common(lines)]


def run(seconds: float, spy: str | None) -> int:
    """Run the trial, profile it from its grasp on, print the figures; return an exit code."""
    from bench_suite import Listener, suite_processes

    env = common.local_ros('61')
    os.environ.update(env)
    listener = Listener('/stiffness_estimator/predicted_pose', '/push_load_cell/force')
    with tempfile.TemporaryDirectory(prefix='profile_suite_') as tmp:
        trial = subprocess.Popen(
            [sys.executable, '-m', 'softgrip_ros.cli', 'trial', 'run', '4.1', '--fake',
             '--out', str(Path(tmp) / 'trial')], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        profiled = False
        try:
            deadline = time.monotonic() + 120
            while not listener.measuring.is_set() and trial.poll() is None:
                if time.monotonic() > deadline:
                    print('profile_suite: the trial never grasped', file=sys.stderr)
                    return 1
                time.sleep(0.05)
            processes = suite_processes(trial.pid)
            spied = None
            raw = Path(tmp) / 'py-spy.txt'
            if spy is not None:
                if spy not in processes:
                    print(f'profile_suite: no node {spy} (one of {", ".join(processes)})',
                          file=sys.stderr)
                    return 2
                spied = start_py_spy(processes[spy], seconds, raw)
            cores = profile(processes, seconds)
            if spied is not None:
                spied.wait(timeout=seconds + 60)
            top = own_samples(raw) if spied is not None else []
            profiled = True
        finally:
            if not profiled:
                trial.terminate()   # an early return: the trial is not waited out
            trial.wait(timeout=600)
            listener.close()
    total = sum(sum(t.values()) for n, t in cores.items() if n != 'fake_rig')
    print(f'CPU over {seconds:g} s of the grasp, in cores (all nodes but the fake rig: '
          f'{total:.3f})')
    for name, threads in sorted(cores.items(), key=lambda item: -sum(item[1].values())):
        shown = ', '.join(f'{t} {c:.3f}' for t, c in threads.items() if c >= 0.001)
        print(f'  {name:24s} {sum(threads.values()):.3f}: {shown}')
    if top:
        print(f'\n{spy}: share of its samples on top of the stack, by function (py-spy)')
        print('\n'.join(top))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments and profile."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='how long to measure from the grasp on (default 10 s)')
    parser.add_argument('--py-spy', dest='spy', metavar='NODE',
                        help='also sample this node with py-spy (e.g. grasp_force_controller)')
    args = parser.parse_args(argv)
    if not 1.0 <= args.seconds <= 20.0:
        parser.error('--seconds must be 1 to 20: the grasp of protocol 4.1 lasts about 20 s')
    if args.spy is not None and shutil.which('py-spy') is None:
        parser.error('--py-spy needs py-spy on PATH (pip install py-spy)')
    return run(args.seconds, args.spy)


if __name__ == '__main__':
    sys.exit(main())
