"""Take docs/dashboard.png: the dashboard in headless Chromium during the paper's 4.1 trial.

Runs `softgrip trial run 4.1 --fake` and `softgrip dashboard` side by side (on a ROS domain of
its own), opens the page, and saves a screenshot once the trial records at F1 = 7 N, so that
the F1 sweep, the turn and the model's prediction are all on the plots. Needs Debian's
chromium and chromium-driver. Usage: .venv/bin/python tools/dashboard_screenshot.py [OUT.png]
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parent.parent
# The page test's Chromium set-up, from the tests' helpers (test/support/browser.py).
sys.path.insert(0, str(ROOT / 'test'))

from support.browser import chromium  # noqa: E402

AT = 'recording at F1 = 7 N'


def main() -> int:
    """Run the trial and the dashboard, and save the screenshot."""
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / 'docs' / 'dashboard.png'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='96',
               RCUTILS_LOGGING_BUFFERED_STREAM='0')
    with tempfile.TemporaryDirectory(prefix='softgrip-screenshot-') as tmp:
        log = Path(tmp) / 'dashboard.log'
        with open(log, 'w') as sink:
            dashboard = subprocess.Popen(
                [sys.executable, '-m', 'softgrip_ros.cli', 'dashboard', '--port', '0'],
                stdout=sink, stderr=subprocess.STDOUT, env=env)
        trial = subprocess.Popen(
            [sys.executable, '-m', 'softgrip_ros.cli', 'trial', 'run', '4.1', '--fake',
             '--assume-fitted', '--out', str(Path(tmp) / 'trial')],
            stdout=subprocess.DEVNULL, stderr=open(Path(tmp) / 'trial.log', 'w'), env=env)
        browser = chromium(Path(tmp) / 'profile')
        try:
            started = time.monotonic() + 60
            while not (match := re.search(r'open (http://\S+)', log.read_text())):
                if dashboard.poll() is not None or time.monotonic() > started:
                    print(f'the dashboard did not start: {log.read_text()[-1500:]}',
                          file=sys.stderr)
                    return 1
                time.sleep(0.1)
            browser.get(match.group(1))
            deadline = time.monotonic() + 240
            while AT not in browser.find_element('id', 'trial').text:
                if trial.poll() is not None or time.monotonic() > deadline:
                    print(f'the trial ended before "{AT}": '
                          + (Path(tmp) / 'trial.log').read_text()[-1500:], file=sys.stderr)
                    return 1
                time.sleep(0.1)
            time.sleep(0.3)
            browser.save_screenshot(str(out))
            print(f'saved {out}')
        finally:
            browser.quit()
            trial.send_signal(signal.SIGINT)
            trial.wait(timeout=120)
            dashboard.send_signal(signal.SIGINT)
            dashboard.wait(timeout=30)
    return 0


if __name__ == '__main__':
    sys.exit(main())
