"""The load_cell node with real rclpy on the fake rig's ports: forces, tare, span, faults."""

from __future__ import annotations

import math
from pathlib import Path
import threading
import time

from geometry_msgs.msg import Vector3Stamped, WrenchStamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import load_load_cell_calibration
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import ConfigError
from softgrip_ros.model.rig import load_rig
from softgrip_ros.nodes.load_cell import LoadCellNode
from softgrip_ros.sim.fake_rig import FakeRig

from support.spun import Spun
from support.waiting import wait_for

RIG = Path(__file__).resolve().parents[2] / 'config/rig.yaml'
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


class Motors:
    """The host side of both motor ports: keeps commanding drives (a function of time)."""

    def __init__(self, rig: FakeRig) -> None:
        self.ports = [SerialPort(str(rig.ports[name].path), 460800, timeout=0.01)
                      for name in ('motor_grasp', 'motor_push')]
        self.drives = lambda t: (0.0, 0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq, start = 0, time.monotonic()
        while not self._stop.is_set():
            for port, drive in zip(self.ports, self.drives(time.monotonic() - start)):
                port.write(protocol.encode(protocol.MotorCommand(0, True, drive, 100), seq, 0))
                port.read(4096)  # the acknowledgements, unread otherwise
            seq = (seq + 1) % protocol.SEQ_MODULO
            self._stop.wait(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for port in self.ports:
            port.close()


@pytest.fixture
def fake(tmp_path):
    rig = FakeRig(load_rig(RIG), run_dir=tmp_path / 'ports', seed=4)
    stop = threading.Event()
    thread = threading.Thread(target=rig.run_realtime, args=(stop,), daemon=True)
    thread.start()
    motors = Motors(rig)
    yield rig, motors
    motors.close()
    stop.set()
    thread.join(timeout=5)
    rig.close()


class Cell(Spun):
    """A load_cell node under a name, with a probe subscribed to its topics."""

    def __init__(self, context, name: str, params: dict) -> None:
        node = LoadCellNode(context=context, cli_args=['--ros-args', '-r', f'__node:={name}'],
                            parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in params.items()])
        super().__init__(context, node, f'{name}_probe', f'softgrip load_cell {name}')
        self.name = name
        self.forces, self.raw = [], []
        self.probe.create_subscription(WrenchStamped, f'/{name}/force', self.forces.append,
                                       DEEP)
        self.probe.create_subscription(Vector3Stamped, f'/{name}/raw', self.raw.append, DEEP)

    def call(self, service: str, timeout: float = 30.0) -> Trigger.Response:
        """Call one of this cell's services."""
        return super().call(f'/{self.name}/{service}', timeout)

    def recent(self, n: int) -> np.ndarray:
        return np.array([m.wrench.force.x for m in list(self.forces)[-n:]])


@pytest.fixture
def cells(ros):
    made = []

    def build(name, params):
        made.append(Cell(ros, name, params))
        return made[-1]
    yield build
    for cell in made:
        cell.close()


def port_params(rig, port: str, **extra) -> dict:
    return {'port': str(rig.ports[port].path), 'axis': 'x', **extra}


def test_a_known_force_comes_out_within_noise_after_tare_and_span(fake, cells, tmp_path):
    rig, motors = fake
    # Deliberately wrong starting numbers: tare and span must find the real ones.
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp', offset=0.0,
                                                scale=1000.0, reference_force=30.0,
                                                calibration_file=str(tmp_path / 'grasp.yaml')))
    assert wait_for(lambda: len(cell.forces) > 20)
    tare = cell.call('tare')
    assert tare.success, tare.message
    motors.drives = lambda t: (0.5, 0.0)  # 30 N on motor 1, the cell in its path
    assert wait_for(lambda: abs(rig.last.grasp_load - 30.0) < 0.05)
    time.sleep(0.3)
    span = cell.call('calibrate_span')
    assert span.success, span.message
    calibration = load_load_cell_calibration(tmp_path / 'grasp.yaml')
    assert calibration.offset == pytest.approx(-35000, abs=60)
    # The span used the commanded 30 N; the true load differs by the motor's friction, a
    # little, so the scale is held to the emulator's 20000 counts/N within 0.5 %.
    assert calibration.scale == pytest.approx(20000.0, rel=0.005)
    done = time.time_ns()

    def after_span() -> np.ndarray:
        # By stamp: messages from before the span may still be queued for the probe.
        return np.array([m.wrench.force.x for m in list(cell.forces)
                         if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec > done])
    assert wait_for(lambda: len(after_span()) > 40)
    # Within the cell's noise (40 counts = 2 mN) and the span's own error.
    assert after_span().mean() == pytest.approx(rig.last.grasp_load, abs=0.15)
    # Latched: a subscriber that comes late still gets the calibration in use.
    texts = []
    cell.probe.create_subscription(String, '/grasp_load_cell/calibration', texts.append,
                                   QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                              durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert wait_for(lambda: texts and f'scale: {calibration.scale}' in texts[-1].data)
    stamps = [m.header.stamp.sec * 1e9 + m.header.stamp.nanosec for m in cell.forces]
    assert stamps == sorted(stamps)
    assert cell.forces[-1].header.frame_id == 'load_cell'


def test_tare_and_span_refuse_an_unsteady_signal(fake, cells):
    rig, motors = fake
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp'))
    motors.drives = lambda t: (0.3 + 0.2 * math.sin(2.0 * math.pi * 2.0 * t), 0.0)
    assert wait_for(lambda: rig.last.grasp_load > 5.0)
    offset = cell.node.calibration.offset
    for service in ('tare', 'calibrate_span'):
        response = cell.call(service)
        assert not response.success and 'unsteady' in response.message, response.message
    assert cell.node.calibration.offset == offset


def test_two_instances_run_side_by_side_under_their_own_names_and_files(fake, cells, tmp_path):
    rig, motors = fake
    grasp = cells('grasp_load_cell', port_params(
        rig, 'load_cell_grasp', offset=-35000.0, scale=20000.0,
        calibration_file=str(tmp_path / 'grasp.yaml')))
    push = cells('push_load_cell', port_params(
        rig, 'load_cell_push', offset=12000.0, scale=40000.0,
        calibration_file=str(tmp_path / 'push.yaml')))
    motors.drives = lambda t: (0.5, 0.25)  # 30 N grasp, 5 N from motor 2
    assert wait_for(lambda: rig.last.push_load > 4.0 and abs(rig.last.grasp_load - 30.0) < 0.5)
    # Each reads its own cell (the probe may lag the publisher a little: wait for it).
    assert wait_for(lambda: len(grasp.forces) > 20 and abs(
        grasp.recent(10).mean() - rig.last.grasp_load) < 0.2)
    assert wait_for(lambda: len(push.forces) > 20 and abs(
        push.recent(10).mean() - rig.last.push_load) < 0.2)
    motors.drives = lambda t: (0.5, -0.25)  # motor 2 pulls its probe away: no load on it
    assert wait_for(lambda: rig.last.push_load == 0.0)
    time.sleep(0.3)
    assert push.call('tare').success
    # Each instance keeps its own file: the push cell's tare went to push.yaml alone.
    assert load_load_cell_calibration(tmp_path / 'push.yaml').offset == pytest.approx(
        12000, abs=60)
    assert not (tmp_path / 'grasp.yaml').exists()


def test_saturation_unplug_garbage_and_crc_errors_give_diagnostics_and_recovery(fake, cells):
    rig, motors = fake
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp', offset=-35000.0,
                                                scale=20000.0, stale_timeout=0.3))
    assert wait_for(lambda: len(cell.forces) > 20)
    board = rig.load_cell_boards[0]
    with rig.lock:
        board.saturated = True
    assert wait_for(lambda: cell.raw and cell.raw[-1].vector.z == 1.0)
    count = len(cell.forces)
    assert wait_for(lambda: cell.status() is not None and 'saturated' in cell.status().message)
    assert cell.status().level == b'\x02'
    assert len(cell.forces) <= count + 1  # a clipping code is never a force
    with rig.lock:
        board.saturated = False
        board.inject_garbage(40)
        board.corrupt_next_crc()
    count = len(cell.forces)
    assert wait_for(lambda: len(cell.forces) > count + 20)
    assert wait_for(lambda: cell.value('bad_crc') not in (None, '0')
                    and cell.value('garbage_bytes') not in (None, '0'))
    with rig.lock:
        rig.ports['load_cell_grasp'].unplug()
    assert wait_for(lambda: cell.status() is not None and 'disconnected' in cell.status().message)
    with rig.lock:
        rig.ports['load_cell_grasp'].plug()
    count = len(cell.forces)
    assert wait_for(lambda: len(cell.forces) > count + 20)
    assert wait_for(lambda: cell.status().message == 'streaming')
    # No bad value ever went out: the cube was never grasped, the cell read about nothing.
    forces = np.array([m.wrench.force.x for m in cell.forces])
    assert np.isfinite(forces).all() and np.abs(forces).max() < 0.1


def test_a_frozen_cell_publishes_no_force_says_error_and_recovers(fake, cells):
    rig, _ = fake
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp', offset=-35000.0,
                                                scale=20000.0, stale_timeout=0.3))
    assert wait_for(lambda: len(cell.forces) > 20)
    with rig.lock:
        rig.load_cell_boards[0].stuck = True   # the board resends one count, freshly stamped
    assert wait_for(lambda: cell.status() is not None
                    and cell.status().message.startswith('readings frozen'))
    assert cell.status().level == b'\x02'
    count = len(cell.forces)
    time.sleep(0.5)
    assert len(cell.forces) == count   # fresh frames, but no force from them
    assert cell.raw[-1].vector.x == cell.raw[-2].vector.x
    with rig.lock:
        rig.load_cell_boards[0].stuck = False
    assert wait_for(lambda: len(cell.forces) > count + 20)
    assert wait_for(lambda: cell.status().message == 'streaming')
    assert int(cell.value('frozen_samples')) > 0


@pytest.mark.parametrize('params, message', [
    ({'rate': 50.0}, 'rate must be 10 or 80'),
    ({'axis': 'w'}, 'axis must be one of x, y, z'),
    ({'sign': 0}, 'sign must be 1 or -1'),
    ({'scale': 0.0}, 'scale must not be zero'),
    ({'median_window': 4}, 'median_window must be 0'),
    ({'port': 'fake_rig:'}, 'after fake_rig: comes a port name'),
    ({'rate': 200.0}, 'out of range'),
])
def test_bad_parameters_are_one_line_errors(ros, params, message):
    with pytest.raises(ConfigError, match=message) as caught:
        LoadCellNode(context=ros, parameter_overrides=[Parameter(k, value=v)
                                                        for k, v in params.items()])
    assert '\n' not in str(caught.value)


def test_a_bad_calibration_file_is_one_line(ros, tmp_path):
    path = tmp_path / 'cell.yaml'
    path.write_text('softgrip_load_cell_calibration: {version: 1, offset: 0, scale: 0}\n')
    with pytest.raises(ConfigError, match='scale: must not be zero'):
        LoadCellNode(context=ros, parameter_overrides=[
            Parameter('calibration_file', value=str(path))])


def test_a_reference_force_changed_at_run_time_is_the_one_the_span_uses(fake, cells):
    rig, motors = fake
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp', offset=-35000.0))
    motors.drives = lambda t: (0.5, 0.0)
    assert wait_for(lambda: abs(rig.last.grasp_load - 30.0) < 0.05)
    time.sleep(0.3)
    # Tell it the 30 N are 15 N: the scale must come out twice the emulator's.
    assert cell.node.set_parameters([Parameter('reference_force', value=15.0)])[0].successful
    response = cell.call('calibrate_span')
    assert response.success, response.message
    assert cell.node.calibration.scale == pytest.approx(40000.0, rel=0.01)
    refused = cell.node.set_parameters([Parameter('rate', value=10.0)])[0]
    assert not refused.successful  # device parameters are read-only


def test_ascii_lines_without_timestamps_keep_every_sample(tmp_path, cells):
    rig = FakeRig(load_rig(RIG), run_dir=tmp_path / 'ports', seed=6, load_cell_protocol='ascii')
    rig.load_cell_boards[0].ascii_timestamp = False
    stop = threading.Event()
    thread = threading.Thread(target=rig.run_realtime, args=(stop,), daemon=True)
    thread.start()
    try:
        cell = cells('grasp_load_cell', port_params(
            rig, 'load_cell_grasp', protocol='ascii', ascii_timestamp=False,
            offset=-35000.0, scale=20000.0))
        assert wait_for(lambda: len(cell.forces) > 10)
        board = rig.load_cell_boards[0]
        sent, published = board.frames_sent, cell.node.published
        assert wait_for(lambda: board.frames_sent > sent + 160)
        # Lines arrive several to a read; each is kept (back-dated by the HX711's period),
        # none dropped as out of order: published keeps pace with what the board sent.
        assert wait_for(lambda: cell.node.published - published
                        >= 0.97 * (board.frames_sent - sent) - 2)
        assert cell.node.pipeline.order.dropped == 0
        assert wait_for(lambda: cell.value('stamp_source') == 'arrival')
    finally:
        stop.set()
        thread.join(timeout=5)
        rig.close()


@pytest.mark.parametrize('step_s', [-10.0, 10.0])
def test_a_wall_clock_step_moves_the_published_epoch_and_drops_nothing(fake, cells, monkeypatch,
                                                                      step_s):
    # An NTP step (or a user setting the date) as Python sees it: time.time_ns jumps. Stamps
    # are mapped on the monotonic clock, so the step reaches only the published epoch: every
    # sample still comes out, in order, stamped by the new wall clock at once.
    rig, _ = fake
    cell = cells('grasp_load_cell', port_params(rig, 'load_cell_grasp'))
    assert wait_for(lambda: len(cell.forces) > 40)
    stats = cell.node.decoder.stats
    real_ns = time.time_ns
    monkeypatch.setattr(time, 'time_ns', lambda: real_ns() + round(step_s * 1e9))
    stepped_at = real_ns()
    decoded, published = stats.samples, cell.node.published
    assert wait_for(lambda: stats.samples > decoded + 160)   # two seconds of samples
    assert wait_for(lambda: cell.node.published - published >= stats.samples - decoded - 1)
    assert cell.node.pipeline.order.dropped == 0
    newest = cell.forces[-1].header.stamp
    newest_ns = newest.sec * 10**9 + newest.nanosec
    assert abs(newest_ns - time.time_ns()) < 0.5e9   # on the stepped clock, within jitter
    after = [m for m in cell.forces
             if abs(m.header.stamp.sec + step_s - stepped_at * 1e-9) < 60.0]
    assert len(after) > 100
