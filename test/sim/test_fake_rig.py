"""The fake rig end to end: real pyserial and the real parsers on its ports, no hardware."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.devices import protocol
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import DeviceError
from softgrip_ros.model.rig import load_rig
from softgrip_ros.sim.fake_rig import FakeRig

RIG = Path(__file__).resolve().parents[2] / 'config/rig.yaml'


class Host:
    """The driver side of one port: pyserial and a parser."""

    def __init__(self, path):
        # The rig writes in this thread before each poll, so nothing is worth waiting for: a
        # 10 ms read timeout cost each poll's last, empty read 10 ms (30 s of this module's 33).
        self.port = SerialPort(str(path), 460800, timeout=0.0001)
        self.parser = protocol.BinaryParser()
        self.frames = []

    def poll(self):
        if self.port is None:
            return
        while True:
            try:
                data = self.port.read(4096)
            except DeviceError:
                self.port.close()
                self.port = None  # unplugged: this host is gone, as a driver's port would be
                return
            if not data:
                return
            self.frames += self.parser.feed(data)

    def of(self, kind):
        return [f for f in self.frames if isinstance(f.message, kind)]


@pytest.fixture
def rig(tmp_path):
    fake = FakeRig(load_rig(RIG), run_dir=tmp_path, seed=5)
    hosts = {name: Host(port.path) for name, port in fake.ports.items()}
    yield fake, hosts
    for host in hosts.values():
        if host.port is not None:
            host.port.close()
    fake.close()


def run(fake, hosts, seconds, commands=None):
    seq = 0
    for step in range(round(seconds * 1000)):
        if commands is not None and step % 5 == 0:
            for port, drive in zip(('motor_grasp', 'motor_push'), commands):
                hosts[port].port.write(protocol.encode(
                    protocol.MotorCommand(0, True, drive, 100), seq, 0))
            seq += 1
        fake.step()
        if step % 10 == 0:
            for host in hosts.values():
                host.poll()
    for host in hosts.values():
        host.poll()


def test_the_devices_stream_the_true_state_through_real_ports(rig):
    fake, hosts = rig
    run(fake, hosts, 1.0)
    imu = hosts['imu'].of(protocol.ImuRaw)
    assert len(imu) == pytest.approx(1000, abs=5)
    # At rest the accelerometer reads +1 g along the cube's z (the support carries it).
    assert np.mean([f.message.accel[2] for f in imu]) == pytest.approx(16384, abs=600)
    cells = hosts['load_cell_grasp'].of(protocol.LoadCellRaw)
    assert len(cells) == pytest.approx(80, abs=2)
    assert np.mean([f.message.counts[0] for f in cells]) == pytest.approx(-35000, abs=100)
    assert hosts['motor_grasp'].of(protocol.Heartbeat)
    assert hosts['motor_push'].of(protocol.Heartbeat)
    for host in hosts.values():
        assert host.parser.stats.dropped == 0 and host.parser.stats.lost_frames == 0


def test_a_commanded_grasp_is_measured_and_released_when_commands_stop(rig):
    fake, hosts = rig
    run(fake, hosts, 1.5, commands=(0.5, 0.0))  # 30 N on motor 1
    assert fake.last.grasp_load == pytest.approx(30.0, rel=0.01)
    cells = hosts['load_cell_grasp'].of(protocol.LoadCellRaw)
    assert cells[-1].message.counts == (pytest.approx(-35000 + 20000 * 30.0, abs=500),)
    assert hosts['load_cell_push'].of(protocol.LoadCellRaw)[-1].message.counts == (
        pytest.approx(12000, abs=500),)  # its probe not pushing: the offset alone
    acks = [f.message for f in hosts['motor_grasp'].of(protocol.MotorAck)]
    assert acks and all(a.applied == pytest.approx(0.5) for a in acks[-10:])
    # The host falls silent: the driver firmware zeroes the motor after its timeout.
    run(fake, hosts, 1.0)
    assert [board.drives(fake.time) for board in fake.motor_boards] == [(0.0,), (0.0,)]
    assert fake.last.grasp_load < 1.0


def test_the_imu_sees_the_cube_turn_under_f1(rig):
    fake, hosts = rig
    run(fake, hosts, 1.5, commands=(0.5, 0.0))
    hosts['imu'].frames.clear()
    run(fake, hosts, 0.3, commands=(0.5, 0.5))  # 10 N of F1 arrives
    gyro = np.array([f.message.gyro for f in hosts['imu'].of(protocol.ImuRaw)])
    # theta_y turns negative and theta_z positive (docs/MODEL.md); rates in counts.
    peak = gyro[np.abs(gyro[:, 1]).argmax()]
    assert peak[1] < -reg.gyro_scale(0) * 0.05 and gyro[:, 2].max() > reg.gyro_scale(0) * 0.05


def test_unplugging_one_port_leaves_the_others_streaming(rig):
    fake, hosts = rig
    run(fake, hosts, 0.2)
    fake.ports['imu'].unplug()
    cells_before = len(hosts['load_cell_grasp'].of(protocol.LoadCellRaw))
    run(fake, hosts, 0.2)
    assert hosts['imu'].port is None  # its host saw the unplug as an error
    assert len(hosts['load_cell_grasp'].of(protocol.LoadCellRaw)) > cells_before
    fake.ports['imu'].plug()
    hosts['imu'] = Host(fake.ports['imu'].path)  # a driver reopens the same path
    run(fake, hosts, 0.2)
    assert len(hosts['imu'].of(protocol.ImuRaw)) > 150


def test_the_ideal_imu_reading_is_rigid_body_kinematics_in_sensor_axes(tmp_path):
    fake = FakeRig(load_rig(RIG), run_dir=tmp_path)
    try:
        state = fake.physics.state
        state.pose[:] = [1e-4, -2e-4, 3e-4, 2e-3, -1e-3, 4e-3]
        state.twist[:] = [0.01, 0.0, -0.02, 0.3, -0.5, 0.2]
        fake.physics.acceleration = [0.4, -0.1, 0.2, 5.0, 2.0, -3.0]
        truth = fake.imu_truth()
    finally:
        fake.close()
    # Independently: a + alpha x r + w x (w x r) + g z, rotated into the turned sensor frame.
    r = np.asarray(fake.devices.imu_position)
    omega, alpha = np.array(state.twist[3:]), np.array([5.0, 2.0, -3.0])
    world = (np.array([0.4, -0.1, 0.2]) + np.cross(alpha, r)
             + np.cross(omega, np.cross(omega, r)) + [0.0, 0.0, 9.80665])
    to_sensor = Rotation.from_rotvec(state.pose[3:]).as_matrix().T
    # Small-angle frame change: agreement to second order in the 4 mrad tilt.
    np.testing.assert_allclose(truth.specific_force, to_sensor @ world, atol=2e-4)
    np.testing.assert_allclose(truth.angular_rate, to_sensor @ omega, atol=1e-5)


def test_a_stalled_rig_skips_steps_but_its_boards_clocks_keep_the_wall_clocks_pace(rig):
    import threading
    import time

    fake, hosts = rig
    stop = threading.Event()
    stalled = []

    def on_step():
        if fake.time > 0.2 and not stalled:
            # The machine is busy: the rig's next wake is 0.4 s late, and it skips what it
            # missed. (A stall inside a burst is caught up instead; one between is skipped.)
            stalled.append(fake.wake_period)
            fake.wake_period = 0.4
            threading.Timer(0.1, lambda: setattr(fake, 'wake_period', stalled[0])).start()
        if fake.time > 0.5:
            stop.set()

    started = time.monotonic()
    fake.run_realtime(stop, on_step)
    wall = time.monotonic() - started
    for host in hosts.values():
        host.poll()
    assert fake.skipped_seconds == pytest.approx(0.4, abs=0.1)
    cells = hosts['load_cell_grasp'].of(protocol.LoadCellRaw)
    board = fake.load_cell_boards[0]
    newest_us = (cells[-1].device_time_us - board._boot_offset_us) % protocol.TIME_MODULO
    # Device time spans the wall-clock time, stall included, not only the simulated time.
    assert newest_us / 1e6 == pytest.approx(wall, abs=0.05)
    assert newest_us / 1e6 > fake.time + 0.3
