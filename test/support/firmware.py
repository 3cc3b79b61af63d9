"""The rig's firmware for tests: built once per run by firmware/Makefile, run on simavr.

:func:`firmware_build` runs ``make -C firmware tests`` once per test run: the three sketches,
the test builds, the protocol library for the host, and the simavr harness
(firmware/sim/softgrip_sim). Where a Debian package it needs is missing, the test is skipped
with one line naming the packages and the command that installs them; under CI (``CI`` set, as
.ci/run does after installing them) it fails instead, so CI never passes a firmware test it did
not run.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / 'firmware'
BUILD = FIRMWARE / 'build'
#: A file each Debian package installs, for the one-line message when one is missing.
PACKAGE_FILES = {
    'arduino-mk': '/usr/share/arduino/Arduino.mk',
    'arduino-core-avr': '/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h',
    'gcc-avr': '/usr/bin/avr-gcc',
    'avr-libc': '/usr/lib/avr/include/avr/io.h',
    'simavr': '/usr/bin/simavr',
    'libsimavr-dev': '/usr/include/simavr/sim_avr.h',
    'libelf-dev': '/usr/include/libelf.h',
    'pkg-config': '/usr/bin/pkg-config',
}
_built: Path | None = None
_failure: str | None = None


def missing_packages() -> list[str]:
    """Return the Debian packages of :data:`PACKAGE_FILES` that are not installed."""
    return [name for name, path in PACKAGE_FILES.items() if not Path(path).exists()]


def _unavailable(reason: str) -> None:
    if os.environ.get('CI'):
        pytest.fail(reason)
    pytest.skip(reason)


def firmware_build() -> Path:
    """Build everything the firmware tests use (once per run); return firmware/build."""
    global _built, _failure
    if _built is not None:
        return _built
    if missing := missing_packages():
        _unavailable(f'firmware tests need the Debian packages {" ".join(missing)} '
                     f'(apt install {" ".join(missing)})')
    if _failure is None:
        done = subprocess.run(['make', '--no-print-directory', '-C', str(FIRMWARE), 'tests'],
                              capture_output=True, text=True, timeout=600)
        if done.returncode != 0:
            _failure = ('make -C firmware tests failed:\n'
                        f'{done.stdout[-3000:]}{done.stderr[-3000:]}')
        else:
            _built = BUILD
    if _failure is not None:
        pytest.fail(_failure)
    return BUILD


def elf(name: str, board: str = 'uno') -> Path:
    """Return the ELF of build ``name``: a sketch, or a test build (motor_driver_board_hang)."""
    return firmware_build() / f'{name}-{board}' / f'{name}.elf'


def start_board(name: str, *options: str, priority: int = 0):
    """Start build ``name`` on the harness (firmware/sim/simboard.SimulatedBoard)."""
    return SimulatedBoard(elf(name), *options, priority=priority)


sys.path.insert(0, str(FIRMWARE / 'sim'))
from simboard import Event, SimulatedBoard, parse_stats, pwm_events  # noqa: E402

__all__ = ['Event', 'SimulatedBoard', 'elf', 'firmware_build', 'missing_packages',
           'parse_stats', 'pwm_events', 'start_board']
