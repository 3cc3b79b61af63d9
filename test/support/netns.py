"""Two computers on one machine: two network namespaces joined by a veth pair.

:class:`TwoComputers` makes a ``rig`` and a ``workstation`` namespace, each with its own
loopback and one end of a veth pair (its own address on a private /30), and removes them
again. A process started with :meth:`TwoComputers.start` runs in one of them through
``ip netns exec``: its Fast DDS sees only that namespace's interfaces, so the two sides meet
over the veth link alone, as two machines meet over a cable. Setting the link down is a
partition; this kernel has no netem, so delay and loss cannot be shaped.

Making namespaces needs root and iproute2. Without them the tests are skipped with one line,
and under CI (``CI`` set) they fail instead: CI never passes a test it did not run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import pytest

SIDES = ('rig', 'workstation')
#: Fast DDS must look past this namespace's loopback to find the other side.
DISCOVERY = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)


def unavailable(reason: str) -> None:
    """Skip with ``reason``, or fail under CI."""
    if os.environ.get('CI'):
        pytest.fail(reason)
    pytest.skip(reason)


class TwoComputers:
    """The rig's computer and the workstation as network namespaces; see the module."""

    def __init__(self, tag: str) -> None:
        if shutil.which('ip') is None:
            unavailable('two-computer tests need iproute2 (apt install iproute2)')
        if os.geteuid() != 0:
            unavailable('two-computer tests make network namespaces, which needs root')
        # Names unique to this test process; an interface name has at most 15 characters.
        base = f'sg{os.getpid() % 100000}{tag}'[:11]
        self.namespaces = {side: f'{base}_{side[0]}' for side in SIDES}
        self.interfaces = {side: f'{base}v{side[0]}' for side in SIDES}
        octet = os.getpid() % 250
        self.addresses = {'rig': f'10.254.{octet}.1', 'workstation': f'10.254.{octet}.2'}
        self.processes: list[subprocess.Popen] = []
        self._made: list[str] = []
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _make(self) -> None:
        for side in SIDES:
            done = _ip('netns', 'add', self.namespaces[side])
            if done.returncode != 0:
                unavailable(f'cannot make a network namespace: {done.stderr.strip()}')
            self._made.append(self.namespaces[side])
        rig, ws = self.interfaces['rig'], self.interfaces['workstation']
        steps = [('link', 'add', rig, 'type', 'veth', 'peer', 'name', ws)]
        for side in SIDES:
            ns, dev = self.namespaces[side], self.interfaces[side]
            steps += [('link', 'set', dev, 'netns', ns),
                      ('-n', ns, 'addr', 'add', f'{self.addresses[side]}/30', 'dev', dev),
                      ('-n', ns, 'link', 'set', dev, 'up'),
                      ('-n', ns, 'link', 'set', 'lo', 'up')]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                raise RuntimeError(f'ip {" ".join(step)}: {done.stderr.strip()}')

    def environment(self, side: str, home: Path) -> dict[str, str]:
        """Return the environment of a process on ``side``: SUBNET discovery, its own run dir."""
        runtime = home / f'xdg_{side}'
        runtime.mkdir(parents=True, exist_ok=True)
        return {**os.environ, **DISCOVERY, 'XDG_RUNTIME_DIR': str(runtime)}

    def start(self, side: str, argv: list[str], home: Path, *, log: Path,
              stdin: int | None = subprocess.DEVNULL) -> subprocess.Popen:
        """Start ``argv`` on ``side``, its output (both streams) in ``log``."""
        with open(log, 'w') as out:
            process = subprocess.Popen(
                ['ip', 'netns', 'exec', self.namespaces[side], *argv], stdout=out,
                stderr=subprocess.STDOUT, stdin=stdin, env=self.environment(side, home),
                start_new_session=True, text=True)
        self.processes.append(process)
        return process

    def run(self, side: str, argv: list[str], home: Path,
            timeout: float) -> subprocess.CompletedProcess:
        """Run ``argv`` on ``side`` to its end and return what it printed."""
        return subprocess.run(['ip', 'netns', 'exec', self.namespaces[side], *argv],
                              capture_output=True, text=True, timeout=timeout,
                              env=self.environment(side, home))

    def softgrip(self, *args: str) -> list[str]:
        """Return the argv of the softgrip command with ``args``."""
        return [sys.executable, '-m', 'softgrip_ros.cli', *args]

    def bytes_sent(self, side: str) -> int:
        """Return how many bytes ``side`` has sent over the veth link so far."""
        done = _ip('-n', self.namespaces[side], '-s', '-j', 'link', 'show', 'dev',
                   self.interfaces[side])
        return int(json.loads(done.stdout)[0]['stats64']['tx']['bytes'])

    def link(self, up: bool) -> None:
        """Set the veth link up or down (on the rig's side: both ends lose their carrier)."""
        done = _ip('-n', self.namespaces['rig'], 'link', 'set', self.interfaces['rig'],
                   'up' if up else 'down')
        if done.returncode != 0:
            raise RuntimeError(f'cannot set the link {"up" if up else "down"}: '
                               f'{done.stderr.strip()}')

    def close(self) -> None:
        """Stop every process still running (SIGINT, then SIGKILL), remove the namespaces."""
        for process in self.processes:
            if process.poll() is None:
                try:
                    os.killpg(process.pid, signal.SIGINT)
                    process.wait(timeout=30)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    try:
                        os.killpg(process.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    process.wait(timeout=10)
        for ns in self._made:
            _ip('netns', 'del', ns)   # removes its end of the veth, and so the pair
        self._made.clear()
