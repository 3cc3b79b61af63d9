"""The node suite on the fake rig, as separate processes, without ROS launch.

What ``ros2 run`` would start by hand, one process per node: the fake rig, the IMU driver
(serial, over the rig's ``imu`` pty), both load-cell readers, both force controllers and,
optionally, the stiffness estimator; each with its installed params file and its port pointed
into the run directory. Pure Python (subprocess and signals): the processes talk over Fast
DDS among themselves. Used by tests and benchmarks; each node's output goes to a log file.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from softgrip_ros.errors import SoftgripError
from softgrip_ros.resources import config_file

PR_SET_PDEATHSIG = 1     # linux/prctl.h
#: Ports the fake rig makes, in the order it makes them; the last one marks it ready.
PORTS = ('imu', 'load_cell_grasp', 'load_cell_push', 'motor_grasp', 'motor_push')
#: The order :meth:`FakeSuite.stop` stops nodes in.
STOP_ORDER = ('grasp_force_controller', 'push_force_controller', 'stiffness_estimator',
              'imu_driver', 'grasp_load_cell', 'push_load_cell', 'fake_rig')
#: Pause around each node's exit in :meth:`FakeSuite.stop`: time for the others to process the
#: discovery messages of the one that just left (milliseconds on this machine).
STOP_SETTLE_S = 0.1
#: The fake rig's SCHED_FIFO priority where permitted: below the load-cell readers (35) and
#: the force loops (40), above every normal thread, as hardware would be.
DEVICE_PRIORITY = 30
ESTIMATOR_REMAPS = ('grasp_force:=/grasp_load_cell/force',
                    'external_force:=/push_load_cell/force')


def _terminate_with_parent() -> None:
    """In the child: ask Linux for SIGTERM when the parent dies (a killed trial runner).

    A node in a session of its own no longer gets the terminal's Ctrl-C; without this, a
    runner killed by SIGKILL would leave the whole fake suite running, its controllers enabled.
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
    process: subprocess.Popen | None = None

    def running(self) -> bool:
        """Return whether the process is alive."""
        return self.process is not None and self.process.poll() is None


@dataclass
class FakeSuite:
    """Starts and stops the suite; see the module docstring.

    ``nodes`` picks which of fake_rig, imu_driver, grasp_load_cell, push_load_cell,
    grasp_force_controller, push_force_controller and stiffness_estimator run;
    ``parameters`` adds ``-p name:=value`` arguments per node.
    """

    run_dir: Path
    log_dir: Path
    rig_file: Path | None = None
    #: The rig the estimator models, when it is not the one the fake rig simulates (a study of
    #: a model that is off, or a calibration test); None: the same file.
    model_rig_file: Path | None = None
    rig_name: str = 'fake_rig'
    nodes: tuple[str, ...] = ('fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
                              'grasp_force_controller', 'push_force_controller')
    parameters: dict[str, dict[str, str]] = field(default_factory=dict)
    #: Start the nodes in a session of their own, so that a terminal's Ctrl-C reaches only the
    #: caller (who stops the trial safely and then the suite), not every node at once.
    new_session: bool = False
    processes: dict[str, NodeProcess] = field(default_factory=dict)

    def _argv(self, node: str) -> list[str]:
        run = self.run_dir
        rig = [f'rig_file:={self.rig_file}'] if self.rig_file else []
        table: dict[str, tuple[str, str | None, list[str], list[str]]] = {
            'fake_rig': ('fake_rig', None, [f'run_dir:={run}', *rig,
                                            f'device_priority:={DEVICE_PRIORITY}'],
                         [f'__node:={self.rig_name}']),
            'imu_driver': ('imu_driver', 'imu_fake_rig.yaml',
                           [f'port:={run / "imu"}', "calibration_file:=''",
                            'calibrate_on_start:=true'], []),
            'grasp_load_cell': ('load_cell', 'load_cells.yaml',
                                [f'port:={run / "load_cell_grasp"}', "calibration_file:=''"],
                                ['__node:=grasp_load_cell']),
            'push_load_cell': ('load_cell', 'load_cells.yaml',
                               [f'port:={run / "load_cell_push"}', "calibration_file:=''"],
                               ['__node:=push_load_cell']),
            'grasp_force_controller': ('force_controller', 'force_controllers.yaml',
                                       [f'motor_port:={run / "motor_grasp"}'],
                                       ['__node:=grasp_force_controller']),
            'push_force_controller': ('force_controller', 'force_controllers.yaml',
                                      [f'motor_port:={run / "motor_push"}'],
                                      ['__node:=push_force_controller']),
            'stiffness_estimator': ('stiffness_estimator', 'stiffness_estimator.yaml',
                                    [f'rig_file:={self.model_rig_file}'] if self.model_rig_file
                                    else rig, list(ESTIMATOR_REMAPS)),
        }
        if node not in table:
            raise SoftgripError(f'no node {node!r} in the suite (one of {", ".join(table)})')
        module, params_file, params, remaps = table[node]
        params = params + [f'{k}:={v}' for k, v in self.parameters.get(node, {}).items()]
        argv = [sys.executable, '-m', f'softgrip_ros.nodes.{module}', '--ros-args']
        if params_file:
            argv += ['--params-file', str(config_file(params_file))]
        for p in params:
            argv += ['-p', p]
        for r in remaps:
            argv += ['-r', r]
        return argv

    def start(self, timeout: float = 60.0) -> None:
        """Start the fake rig, wait for its ports, then start the rest."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        order = [n for n in self.nodes if n == 'fake_rig'] + [n for n in self.nodes
                                                              if n != 'fake_rig']
        for node in order:
            entry = NodeProcess(node, self._argv(node), self.log_dir / f'{node}.log')
            self._launch(entry, 'w')
            self.processes[node] = entry
            if node == 'fake_rig':
                self._wait_for_ports(timeout)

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

    def _wait_for_ports(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not (self.run_dir / PORTS[-1]).exists():
            rig = self.processes['fake_rig']
            if not rig.running():
                raise SoftgripError(f'the fake rig exited: {self.tail("fake_rig")}')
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

    def stop(self, timeout: float = 15.0) -> dict[str, int | None]:
        """SIGINT the nodes one at a time; SIGKILL a straggler; return exit codes.

        The controllers go first (each zeroes its motor while its load cell still reads), the
        fake rig last.

        One at a time because Fast DDS 2.14 can deadlock while it destroys a participant that
        has a discovery callback in flight (gdb on a stuck node: ``destroy_participant`` spinning
        in ``DomainParticipant::set_listener`` while a receive thread waits in
        ``onReaderDiscovery``). Seven participants leaving at once keep each other's discovery
        busy (2 stuck nodes in about 100 such stops here); one leaving at a time gives the
        others nothing to discover while they go. ``timeout`` bounds each node's exit (a stuck
        node's own watchdog ends it sooner, ``nodes/_common.teardown_guard``).
        """
        order = sorted(self.processes, key=lambda n: (
            n == 'fake_rig', STOP_ORDER.index(n) if n in STOP_ORDER else len(STOP_ORDER)))
        codes: dict[str, int | None] = {}
        time.sleep(STOP_SETTLE_S)  # what the caller's own nodes just did reaches the suite first
        for name in order:
            process = self.processes[name].process
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
            try:
                codes[name] = process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                codes[name] = None
            time.sleep(STOP_SETTLE_S)  # its goodbye is read by the rest before the next goes
        return codes
