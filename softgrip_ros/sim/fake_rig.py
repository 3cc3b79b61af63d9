"""The whole fake rig: physics, emulated devices and their serial ports, stepped together.

Drivers open the ports in the run directory (``imu``, ``load_cells``, ``motors``) exactly as
they open hardware. :meth:`FakeRig.step` advances one physics period: motor commands from the
host reach the motor board, the physics moves with the drives the board applies, and the IMU
and load-cell boards sample the true state and send frames. :meth:`FakeRig.run_realtime`
paces that to the wall clock; :meth:`FakeRig.run_for` runs as fast as possible. Deterministic
for a given seed (the host's timing aside, in real time).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
from pathlib import Path
import threading
import time

import numpy as np

from softgrip_ros.model.grasp import FloatArray
from softgrip_ros.model.rig import RigDescription, YamlReader
from softgrip_ros.sim.boards import Hx711Channel, ImuBoard, LoadCellBoard, MotorBoard
from softgrip_ros.sim.mpu6050 import Mpu6050Emulator
from softgrip_ros.sim.params import MOTOR_KEYS, physics_params
from softgrip_ros.sim.physics import GRAVITY, Measurements, RigPhysics
from softgrip_ros.sim.pty import PtyPort, default_run_dir

PORT_NAMES = ('imu', 'load_cells', 'motors')
#: The real-time loop wakes this often and runs every physics step that has come due.
WAKE_PERIOD = 0.002


@dataclass(frozen=True)
class DeviceParams:
    """The emulated devices' settings: rig.yaml's imu and load_cells sections, with defaults."""

    imu_position: FloatArray
    load_cell_rate: float
    load_cell_channels: tuple[Hx711Channel, Hx711Channel]
    motor_timeouts: tuple[float, float]


def device_params(rig: RigDescription, source: str = 'rig.yaml') -> DeviceParams:
    """Return the device settings from a loaded rig description."""
    r = YamlReader(source)
    imu = r.mapping(rig.raw.get('imu') or {}, 'imu', {'position'})
    position = (r.vector(imu, 'position', 'imu') if 'position' in imu
                else np.array([0.0, 0.0, 0.4 * rig.edge_length]))
    cells = r.mapping(rig.raw.get('load_cells') or {}, 'load_cells',
                      {'rate', 'grasp', 'push'})
    rate = r.number(cells, 'rate', 'load_cells', default=80.0)
    if rate not in (10.0, 80.0):
        raise r.fail('load_cells.rate', f'an HX711 converts at 10 or 80 samples/s, got {rate}')
    channels = []
    for name, default_scale in (('grasp', 20000.0), ('push', 40000.0)):
        path = f'load_cells.{name}'
        table = r.mapping(cells.get(name) or {}, path,
                          {'offset', 'counts_per_newton', 'noise', 'drift'})
        channels.append(Hx711Channel(
            offset=r.number(table, 'offset', path, positive=False, default=-35000.0),
            counts_per_newton=r.number(table, 'counts_per_newton', path,
                                       positive=False, default=default_scale),
            noise_counts=r.number(table, 'noise', path, positive=False, default=40.0),
            drift_counts_per_s=r.number(table, 'drift', path, positive=False, default=0.5)))
    motors = r.mapping(r.require(rig.raw, 'motors', ''), 'motors', {'grasp', 'push'})
    timeouts = []
    for name in ('grasp', 'push'):
        table = r.mapping(r.require(motors, name, 'motors'), f'motors.{name}', MOTOR_KEYS)
        timeout = r.number(table, 'command_timeout', f'motors.{name}')
        if timeout > 5.0:
            raise r.fail(f'motors.{name}.command_timeout', f'must be at most 5 s, got {timeout}')
        timeouts.append(timeout)
    timeouts = tuple(timeouts)
    return DeviceParams(position, rate, tuple(channels), timeouts)


@dataclass(frozen=True)
class ImuTruth:
    """What an ideal IMU at the mount would read: specific force and rate, sensor axes."""

    specific_force: FloatArray
    angular_rate: FloatArray


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    # np.cross costs several microseconds for two 3-vectors; this runs every physics step.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


class FakeRig:
    """Physics, boards and ports; see the module docstring."""

    def __init__(self, rig: RigDescription, run_dir: Path | None = None, seed: int = 0,
                 load_cell_protocol: str = 'binary') -> None:
        self.rig = rig
        self.devices = device_params(rig)
        self.physics = RigPhysics(rig, physics_params(rig))
        self.chip = Mpu6050Emulator(seed=seed)
        self.imu_board = ImuBoard(self.chip, seed=seed + 1, boot_offset_us=1_234_567)
        self.load_cell_board = LoadCellBoard(self.devices.load_cell_channels,
                                             self.devices.load_cell_rate, load_cell_protocol,
                                             seed=seed + 2, boot_offset_us=7_654_321)
        self.motor_board = MotorBoard(self.devices.motor_timeouts, seed=seed + 3,
                                      boot_offset_us=42)
        self.run_dir = Path(run_dir) if run_dir is not None else default_run_dir()
        self.ports = {name: PtyPort(self.run_dir, name) for name in PORT_NAMES}
        self._boards = ((self.imu_board, self.ports['imu']),
                        (self.load_cell_board, self.ports['load_cells']),
                        (self.motor_board, self.ports['motors']))
        self.last: Measurements = self.physics.measure()
        self.overruns = 0
        self.steps = 0
        # Held while stepping, so that fault injection from another thread lands between steps.
        self.lock = threading.Lock()

    @property
    def time(self) -> float:
        """Return the simulation time (s)."""
        return self.physics.state.time

    def imu_truth(self, m: Measurements) -> ImuTruth:
        """Return the ideal IMU reading for a physics state: the mount's specific force."""
        r = self.devices.imu_position
        omega, alpha = m.twist[3:], m.acceleration[3:]
        accel = m.acceleration[:3] + _cross(alpha, r) + _cross(omega, _cross(omega, r))
        force_world = accel + np.array([0.0, 0.0, GRAVITY])  # a - g, with g pointing down
        theta = m.pose[3:]
        # Into the sensor's axes, which turn with the cube (small angles: R^T v = v - theta x v).
        return ImuTruth(force_world - _cross(theta, force_world), omega - _cross(theta, omega))

    def step(self) -> Measurements:
        """Advance one physics period with everything the devices do in it."""
        with self.lock:
            return self._step()

    def _step(self) -> Measurements:
        t = self.physics.state.time
        commands = self.ports['motors'].read()
        if commands:
            self.motor_board.receive(commands, t)
        m = self.physics.step(self.motor_board.drives(t))
        t = m.time
        truth = self.imu_truth(m)
        self.imu_board.feed(t, truth.specific_force, truth.angular_rate)
        self.load_cell_board.feed(t, (m.grasp_load, m.push_load))
        self.motor_board.tick(t)
        for board, port in self._boards:
            data = board.take_output()
            if data:
                port.write(data)
        self.last = m
        self.steps += 1
        return m

    def run_for(self, seconds: float) -> Measurements:
        """Run as fast as possible for ``seconds`` of simulated time."""
        for _ in range(max(1, round(seconds / self.physics.dt))):
            m = self.step()
        return m

    def run_realtime(self, stop: threading.Event,
                     on_step: Callable[[Measurements], None] | None = None) -> None:
        """Step in time with the wall clock until ``stop`` is set.

        Wakes every WAKE_PERIOD and runs the steps that came due, so the ports see bytes in
        bursts of about two milliseconds, as a USB host polls. A step more than 0.1 s behind is
        skipped rather than caught up (counted in ``overruns``): a late fake rig should stall,
        not race.
        """
        dt = self.physics.dt
        start = time.monotonic() - self.time
        while not stop.is_set():
            due = time.monotonic() - start
            if due - self.time > 0.1:
                skipped = math.floor((due - self.time) / dt)
                self.overruns += skipped
                start += skipped * dt
            while self.time + dt <= time.monotonic() - start:
                m = self.step()
                if on_step is not None:
                    on_step(m)
            stop.wait(WAKE_PERIOD)

    def close(self) -> None:
        """Unplug every port."""
        for port in self.ports.values():
            port.close()
