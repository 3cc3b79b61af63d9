"""Headless Chromium for page tests: Debian's chromium, driven by selenium through chromedriver.

Where the browser is missing the test is skipped with the reason and the command that installs
it; under CI (``CI`` set, as .ci/run does after installing both) it fails instead, so CI never
passes a browser test it did not run.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil

import pytest

INSTALL = 'apt install chromium chromium-driver'
#: As root in a container, and on a machine with no internet: no sandbox (it needs user
#: namespaces), no GPU, and none of Chromium's own background connections, which this
#: network refuses many at a time.
FLAGS = ('--headless=new', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--disable-dev-shm-usage', '--window-size=1400,1250')


def chromium(profile: Path):
    """Return a selenium WebDriver on headless Chromium with a fresh profile in ``profile``."""
    binary, driver = shutil.which('chromium'), shutil.which('chromedriver')
    missing = [name for name, path in (('chromium', binary), ('chromedriver', driver))
               if path is None]
    if missing:
        reason = f'{" and ".join(missing)} not installed ({INSTALL}): no browser to test with'
        if os.environ.get('CI'):
            pytest.fail(reason)
        pytest.skip(reason)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in (*FLAGS, f'--user-data-dir={profile}'):
        options.add_argument(flag)
    options.set_capability('goog:loggingPrefs', {'browser': 'ALL'})
    return webdriver.Chrome(service=Service(driver), options=options)


def page_errors(browser) -> list[str]:
    """Return the page's console errors since the last call (a script error, a refused load)."""
    return [entry['message'] for entry in browser.get_log('browser')
            if entry['level'] == 'SEVERE']
