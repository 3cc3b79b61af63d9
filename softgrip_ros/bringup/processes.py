"""The suite as separate processes, one per node, without ROS launch.

What ``ros2 run`` would start by hand: each :class:`~softgrip_ros.bringup.description.NodeSpec`
in a process of its own, its output in a log file. Pure Python (subprocess and signals): the
processes talk over Fast DDS among themselves. The fake-rig suite of trials and tests, and
``softgrip up``, both run on it.
"""

from __future__ import annotations

from collections.abc import Callable
import ctypes
from dataclasses import dataclass
import os
from pathlib import Path
import signal
import subprocess
import time

from softgrip_ros.bringup.description import NodeSpec, stop_order
from softgrip_ros.errors import SoftgripError
from softgrip_ros.resources import config_file

PR_SET_PDEATHSIG = 1     # linux/prctl.h
#: Ports the fake rig makes, in the order it makes them; the last one marks it ready.
FAKE_RIG_PORTS = ('imu', 'load_cell_grasp', 'load_cell_push', 'motor_grasp', 'motor_push')
#: Pause around each node's exit in :meth:`Suite.stop`: time for the others to process the
#: discovery messages of the one that just left (milliseconds on this machine).
STOP_SETTLE_S = 0.1


def _terminate_with_parent() -> None:
    """In the child: ask Linux for SIGTERM when the parent dies (a killed trial runner).

    A node in a session of its own no longer gets the terminal's Ctrl-C; without this, a
    runner killed by SIGKILL would leave the whole suite running, its controllers enabled.
    SIGTERM makes each node shut down as on Ctrl-C: motors to zero first.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the suite then outlives a killed runner


@dataclass
class NodeProcess:
    """One node's process and where its output goes."""

    name: str
    argv: list[str]
    log: Path
    spec: NodeSpec | None = None
    process: subprocess.Popen | None = None

    def running(self) -> bool:
        """Return whether the process is alive."""
        return self.process is not None and self.process.poll() is None


class Suite:
    """Starts, watches and stops the processes of some nodes of the suite.

    ``new_session`` starts the nodes in a session of their own, so that a terminal's Ctrl-C
    reaches only the caller (who stops them in a safe order), not every node at once.
    ``ports_dir``: where a fake rig among the nodes makes its ports; the nodes after it start
    once they exist.
    """

    def __init__(self, specs: list[NodeSpec], log_dir: Path, *, new_session: bool = False,
                 ports_dir: Path | None = None) -> None:
        self.specs = list(specs)
        self.log_dir = Path(log_dir)
        self.new_session = new_session
        self.ports_dir = ports_dir
        self.processes: dict[str, NodeProcess] = {}

    def start(self, timeout: float = 60.0, should_stop: Callable[[], bool] | None = None,
              started: Callable[[str], None] | None = None) -> bool:
        """Start every node in order; after a fake rig, wait for its ports.

        ``should_stop`` is asked before each node (a Ctrl-C while the suite starts: the nodes
        not yet started are left out) and ``started`` hears each node's name once it is
        started. Returns whether every node was started.
        """
        for spec in self.specs:
            if should_stop is not None and should_stop():
                return False
            self.start_node(spec)
            if spec.role == 'rig':
                self._wait_for_ports(spec.name, timeout, should_stop)
            if started is not None:
                started(spec.name)
        return True

    def start_node(self, spec: NodeSpec) -> NodeProcess:
        """Start one node (its log begins afresh)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        params = config_file(spec.params_file) if spec.params_file else None
        entry = NodeProcess(spec.name, spec.argv(params), self.log_dir / f'{spec.name}.log',
                            spec)
        self._launch(entry, 'w')
        self.processes[spec.name] = entry
        return entry

    def _launch(self, entry: NodeProcess, mode: str) -> None:
        with open(entry.log, mode) as log:
            entry.process = subprocess.Popen(
                entry.argv, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ),
                start_new_session=self.new_session,
                preexec_fn=_terminate_with_parent if self.new_session else None)

    def kill(self, node: str) -> int:
        """SIGKILL one node, as a crash would end it; return its exit code."""
        process = self.processes[node].process
        process.kill()
        return process.wait(timeout=10)

    def restart(self, node: str) -> None:
        """Start a node that has exited again, with the same arguments (its log goes on)."""
        entry = self.processes[node]
        if entry.running():
            raise SoftgripError(f'{node} is still running')
        self._launch(entry, 'a')

    def _wait_for_ports(self, rig: str, timeout: float,
                        should_stop: Callable[[], bool] | None = None) -> None:
        if self.ports_dir is None:
            return
        deadline = time.monotonic() + timeout
        while not (self.ports_dir / FAKE_RIG_PORTS[-1]).exists():
            if should_stop is not None and should_stop():
                return
            if not self.processes[rig].running():
                raise SoftgripError(f'the fake rig exited: {self.tail(rig)}')
            if time.monotonic() > deadline:
                raise SoftgripError(f'the fake rig made no ports in {timeout:.0f} s')
            time.sleep(0.05)

    def tail(self, node: str, lines: int = 5) -> str:
        """Return the last lines of a node's log, for error messages."""
        entry = self.processes.get(node)
        if entry is None or not entry.log.exists():
            return ''
        return ' | '.join(entry.log.read_text(errors='replace').splitlines()[-lines:])

    def dead(self) -> list[str]:
        """Return the nodes whose process has exited."""
        return [name for name, entry in self.processes.items() if not entry.running()]

    def stop(self, timeout: float = 15.0,
             on_stopped: Callable[[str, int | None], None] | None = None
             ) -> dict[str, int | None]:
        """SIGINT the nodes one at a time; SIGKILL a straggler; return exit codes.

        The controllers go first (each zeroes its motor while its load cell still reads), the
        fake rig last (:func:`~softgrip_ros.bringup.description.stop_order`).

        One at a time because Fast DDS 2.14 can deadlock while it destroys a participant that
        has a discovery callback in flight (gdb on a stuck node: ``destroy_participant`` spinning
        in ``DomainParticipant::set_listener`` while a receive thread waits in
        ``onReaderDiscovery``). Seven participants leaving at once keep each other's discovery
        busy (2 stuck nodes in about 100 such stops here); one leaving at a time gives the
        others nothing to discover while they go. ``timeout`` bounds each node's exit (a stuck
        node's own watchdog ends it sooner, ``nodes/_common.teardown_guard``); ``on_stopped``
        hears of each exit as it happens.
        """
        specs = {e.spec.name: e.spec for e in self.processes.values() if e.spec is not None}
        order = [s.name for s in stop_order(specs.values())]
        order += [n for n in self.processes if n not in order]
        codes: dict[str, int | None] = {}
        time.sleep(STOP_SETTLE_S)  # what the caller's own nodes just did reaches the suite first
        for name in order:
            codes[name] = self.stop_node(name, timeout)
            if on_stopped is not None:
                try:
                    on_stopped(name, codes[name])
                except Exception:  # noqa: BLE001 - a report must never stop the next node's stop
                    pass
            time.sleep(STOP_SETTLE_S)  # its goodbye is read by the rest before the next goes
        return codes

    def stop_node(self, name: str, timeout: float = 15.0) -> int | None:
        """SIGINT one node and wait for it; SIGKILL it after ``timeout``; return its status."""
        process = self.processes[name].process
        if process is None:
            return None
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        try:
            return process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            return None
