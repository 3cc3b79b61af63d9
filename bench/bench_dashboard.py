"""Benchmark of the dashboard: its CPU while the whole suite runs, as a ratio to the suite's own.

The suite on the fake rig (seven processes, the estimator included) runs at its full rates
(IMU 1 kHz, load cells 80 Hz, both force loops at 500 Hz, enabled and holding a grasp and an
F1), with the dashboard serving one page: headless Chromium when it is installed (its own CPU
is reported beside, as the browser's cost and not the node's), else a reader in this process
that takes the event stream as a page would. CPU is read from /proc for every process, per
one-second window; the figure is the dashboard's CPU over the suite's, p50 and p90 over the
windows (goal <= 0.25).

Baseline, the same run: the same suite with, instead, a bare rclpy node that subscribes to the
same streams with ordinary callbacks and an executor (what a dashboard's subscriber costs
without the take-the-newest design), bench/children/dashboard_child.py.
"""

from __future__ import annotations

import json
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import common
import numpy as np
from table import Row

from softgrip_ros.trials.suite import FakeSuite

TARGET_RATIO = 0.25
CHILD = common.child('dashboard_child.py')
NODES = ('fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
         'grasp_force_controller', 'push_force_controller', 'stiffness_estimator')


class StreamReader(threading.Thread):
    """Reads the dashboard's event stream as a page does; counts its frames."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.frames = 0
        self.stop = threading.Event()

    def run(self) -> None:
        """Read until stopped or the stream ends."""
        with urllib.request.urlopen(self.url + 'api/stream', timeout=10) as stream:
            while not self.stop.is_set():
                line = stream.readline()
                if not line:
                    return
                if line.startswith(b'data: [['):
                    self.frames += len(json.loads(line[6:]))


def chromium_cpu() -> float:
    """Return the CPU time of every Chromium process on the machine so far (s)."""
    total = 0.0
    for entry in Path('/proc').iterdir():
        try:
            if entry.name.isdigit() and 'chrom' in (entry / 'comm').read_text():
                total += common.cpu_seconds(int(entry.name))
        except OSError:
            pass   # it exited meanwhile
    return total


def open_page(url: str, profile: Path):
    """Open the page in headless Chromium; return the driver, or None without Chromium."""
    import shutil

    if not (shutil.which('chromium') and shutil.which('chromedriver')):
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in (*common.CHROMIUM_FLAGS, f'--user-data-dir={profile}'):
        options.add_argument(flag)
    browser = webdriver.Chrome(service=Service(shutil.which('chromedriver')), options=options)
    browser.get(url)
    return browser


def drive(env: dict[str, str], seconds: float) -> subprocess.Popen:
    """Enable both loops and hold a 20 N grasp and a 3 N F1 for ``seconds`` (a child)."""
    return subprocess.Popen([sys.executable, CHILD, 'drive', str(seconds)], env=env,
                            stdout=subprocess.DEVNULL)


def measure(pids: dict[str, int], windows: int) -> dict[str, list[float]]:
    """Return each process's CPU (cores) per one-second window."""
    before = {name: common.cpu_seconds(pid) for name, pid in pids.items()}
    shares: dict[str, list[float]] = {name: [] for name in pids}
    for _ in range(windows):
        start = time.monotonic()
        time.sleep(1.0)
        now = {name: common.cpu_seconds(pid) for name, pid in pids.items()}
        elapsed = time.monotonic() - start
        for name in pids:
            shares[name].append((now[name] - before[name]) / elapsed)
        before = now
    return shares


def phase(root: Path, env: dict[str, str], watcher: str, windows: int) -> dict:
    """Run the suite with ``watcher`` (dashboard or bare) and return CPU per window."""
    suite = FakeSuite(root / 'run', root / 'logs', nodes=NODES)
    suite.start()
    log = root / f'{watcher}.log'
    if watcher == 'dashboard':
        argv = [sys.executable, '-m', 'softgrip_ros.nodes.dashboard', '--ros-args',
                '-p', 'port:=0']
    else:
        argv = [sys.executable, CHILD, 'bare', str(windows + 60)]
    with open(log, 'w') as out:
        process = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                   env={**env, 'RCUTILS_LOGGING_BUFFERED_STREAM': '0'})
    reader = browser = None
    driver = drive(env, windows + 30.0)
    try:
        if watcher == 'dashboard':
            deadline = time.monotonic() + 60
            while not (match := re.search(r'open (http://\S+)', log.read_text())):
                if time.monotonic() > deadline or process.poll() is not None:
                    raise RuntimeError(f'the dashboard did not start: {log.read_text()}')
                time.sleep(0.1)
            browser = open_page(match.group(1), root / 'profile')
            if browser is None:
                reader = StreamReader(match.group(1))
                reader.start()
        time.sleep(12.0)   # the IMU's start-up calibration, the grasp settling
        pids = {name: entry.process.pid for name, entry in suite.processes.items()}
        pids[watcher] = process.pid

        def frames() -> int:
            if browser is not None:
                return browser.execute_script('return window.softgrip.frames')
            return reader.frames if reader else 0
        frames0, browser0 = frames(), chromium_cpu()
        started = time.monotonic()
        shares = measure(pids, windows)
        elapsed = time.monotonic() - started
        result = {'shares': shares}
        if watcher == 'dashboard':
            result['frames_per_s'] = (frames() - frames0) / elapsed
            result['client'] = 'chromium' if browser else 'stream reader'
            if browser:
                result['browser_cores'] = (chromium_cpu() - browser0) / elapsed
        if suite.dead():
            raise RuntimeError(f'suite nodes died: {suite.dead()}')
        return result
    finally:
        if reader:
            reader.stop.set()
        if browser:
            browser.quit()
        driver.send_signal(signal.SIGINT)
        driver.wait(timeout=30)
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
        suite.stop()


def summary(shares: dict[str, list[float]], watcher: str) -> dict:
    """Return per-window suite total, watcher cores and their ratio, as percentiles."""
    suite = np.sum([v for k, v in shares.items() if k != watcher], axis=0)
    mine = np.asarray(shares[watcher])
    ratio = mine / suite

    def pct(values) -> dict:
        return {'p50': float(np.percentile(values, 50)), 'p90': float(np.percentile(values, 90)),
                'samples': len(values)}
    return {'suite_cores': pct(suite), 'watcher_cores': pct(mine), 'ratio': pct(ratio),
            'per_node_cores_p50': {k: float(np.median(v)) for k, v in shares.items()}}


def rows(r: dict) -> list[Row]:
    """Return the summary table's row: the dashboard's CPU as a share of the suite's."""
    return [Row(11, 'dashboard CPU / suite CPU, p90 of 1 s windows', 'share',
                r['dashboard']['ratio']['p90'], r['bare_subscriber']['ratio']['p90'],
                'bare subscriber', ('<=', TARGET_RATIO))]


def main(argv: list[str] | None = None) -> int:
    """Run the dashboard benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--windows', type=int, default=30, help='one-second CPU windows')
    args = parser.parse_args(argv)
    env = common.local_ros('94')
    with tempfile.TemporaryDirectory(prefix='softgrip-bench-dashboard-') as tmp:
        dash = phase(Path(tmp) / 'dashboard', env, 'dashboard', args.windows)
        bare = phase(Path(tmp) / 'bare', env, 'bare', args.windows)
    r = {'dashboard': summary(dash['shares'], 'dashboard'),
         'bare_subscriber': summary(bare['shares'], 'bare'),
         'frames_per_s': dash['frames_per_s'], 'client': dash['client'],
         'browser_cores': dash.get('browser_cores')}
    r['ratio_to_bare_p50'] = (r['dashboard']['watcher_cores']['p50']
                              / r['bare_subscriber']['watcher_cores']['p50'])
    r['meets_target'] = bool(r['dashboard']['ratio']['p90'] <= TARGET_RATIO)
    print('dashboard: CPU while the whole suite runs at full rate (cores, per 1 s window, '
          f'{args.windows} windows)')
    for label, key in (('dashboard', 'dashboard'), ('bare rclpy subscriber', 'bare_subscriber')):
        s = r[key]
        print(f'{label:>22}: p50 {s["watcher_cores"]["p50"]:.3f}, p90 '
              f'{s["watcher_cores"]["p90"]:.3f} cores; suite p50 {s["suite_cores"]["p50"]:.2f} '
              f'cores; ratio to the suite p50 {s["ratio"]["p50"]:.3f}, '
              f'p90 {s["ratio"]["p90"]:.3f}')
    browser = ('' if r['browser_cores'] is None
               else f'; the browser itself {r["browser_cores"]:.2f} cores')
    print(f'page ({r["client"]}): {r["frames_per_s"]:.1f} frames/s received{browser}')
    print(f'dashboard / bare subscriber (p50): {r["ratio_to_bare_p50"]:.2f}')
    print(f'dashboard / suite p90 {r["dashboard"]["ratio"]["p90"]:.3f}; target <= '
          f'{TARGET_RATIO:g}: {common.verdict(r["meets_target"])}')
    common.write_json(args.json, r)
    return 0


if __name__ == '__main__':
    sys.exit(main())
