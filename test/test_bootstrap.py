"""Bad set-up is loud: tools/make-venv stops with one line and never leaves a passing stamp."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / 'tools/make-venv'


def run_bootstrap(tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, 'VENV': str(tmp_path / 'venv'), **env}
    return subprocess.run(['sh', str(SCRIPT)], cwd=ROOT, env=full_env, capture_output=True,
                          text=True, timeout=300)


def test_a_missing_python_is_named_in_one_line(tmp_path):
    result = run_bootstrap(tmp_path, PYTHON='python3-that-does-not-exist')
    assert result.returncode == 1
    assert result.stderr.count('\n') == 1
    assert 'python3-that-does-not-exist not found' in result.stderr
    assert not (tmp_path / 'venv').exists()


def test_a_failed_download_leaves_no_stamp_and_says_so(tmp_path):
    # No index and no config files: pip cannot find anything, as on a machine offline.
    result = run_bootstrap(tmp_path, PYTHON=sys.executable, PIP_NO_INDEX='1',
                           PIP_CONFIG_FILE=os.devnull, PIP_FIND_LINKS='')
    assert result.returncode == 1
    error_lines = [line for line in result.stderr.splitlines() if line]
    assert len(error_lines) == 1
    assert 'pip could not install requirements.txt' in error_lines[0]
    assert not (tmp_path / 'venv/.softgrip-installed').exists()


def test_make_reuses_a_built_venv_until_an_input_changes(tmp_path):
    # A copy of the Makefile and its inputs, so that touching them leaves the real tree alone.
    for name in ('Makefile', 'requirements.txt', 'setup.py', 'setup.cfg', 'package.xml',
                 'tools/make-venv'):
        target = tmp_path / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    stamp = tmp_path / '.venv/.softgrip-installed'
    stamp.parent.mkdir()
    stamp.touch()
    later = time.time() + 10
    os.utime(stamp, (later, later))

    def up_to_date() -> bool:
        result = subprocess.run(['make', '-q', '.venv/.softgrip-installed'], cwd=tmp_path,
                                capture_output=True, text=True)
        return result.returncode == 0

    assert up_to_date()
    os.utime(tmp_path / 'requirements.txt', (later + 10, later + 10))
    assert not up_to_date()
