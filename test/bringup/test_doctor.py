"""`softgrip doctor`'s checks: each one's healthy case, its broken cases and their messages.

The device access is mocked: bytes a board would send (made with the protocol's own encoder),
an I2C bus that answers or not, the graph's node names, a clock.
"""

from __future__ import annotations

import errno
import os
import time
from types import SimpleNamespace

import pytest

from softgrip_ros.bringup import doctor
from softgrip_ros.bringup.doctor import FAIL, OK, WARN, Finding
from softgrip_ros.bringup.rig_ports import parse_rig_ports
from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import (
    ImuCalibration,
    LoadCellCalibration,
    load_calibration,
    load_load_cell_calibration,
    save_calibration,
)


def ports(tmp_path, imu=None, **calibration):
    return parse_rig_ports({
        'imu': imu or {'transport': 'i2c', 'calibration_file': calibration.get('gyro', '')},
        'load_cell_grasp': {'port': '/dev/softgrip/load_cell_grasp',
                            'calibration_file': calibration.get('grasp', '')},
        'load_cell_push': {'port': '/dev/softgrip/load_cell_push', 'protocol': 'ascii',
                           'calibration_file': calibration.get('push', '')},
        'motor_grasp': {'port': '/dev/softgrip/motor_grasp'},
        'motor_push': {'port': '/dev/softgrip/motor_push'},
    }, str(tmp_path / 'rig_ports.yaml'))


def frames(*messages, version: int = 1) -> bytes:
    out = b''
    for seq, message in enumerate(messages):
        out += protocol.encode(message, seq, 1000 * seq)
    return out


BEAT = protocol.Heartbeat(protocol.Heartbeat.STATE_RUNNING, 1, 0)
CELL = protocol.LoadCellRaw((1000,))
IMU = protocol.ImuRaw((0, 0, 16384), 0, (0, 0, 0))


def only(findings: list[Finding]) -> Finding:
    assert len(findings) == 1, findings
    return findings[0]


# 1. clock ---------------------------------------------------------------------------------

def test_clock_ok_on_this_machine():
    assert only(doctor.check_clock()).level == OK


def test_clock_that_goes_back_fails():
    readings = iter([1.0, 2.0, 1.5, 3.0, 4.0, 3.9])
    finding = only(doctor.check_clock(lambda: next(readings), samples=6))
    assert finding.level == FAIL and 'went back 2 times in 6 readings' in finding.message


def test_clock_said_not_monotonic_fails_and_a_coarse_one_warns():
    finding = only(doctor.check_clock(info=SimpleNamespace(monotonic=False, resolution=1e-9)))
    assert finding.level == FAIL and 'not monotonic' in finding.message
    finding = only(doctor.check_clock(info=SimpleNamespace(monotonic=True, resolution=0.01)))
    assert finding.level == WARN and 'resolution 10000 us' in finding.message


# 2. realtime ------------------------------------------------------------------------------

def test_realtime_permitted_or_refused_with_how_to_grant_it():
    assert only(doctor.check_realtime(lambda priority: '')).level == OK
    finding = only(doctor.check_realtime(
        lambda priority: f"not permitted (this user's rtprio limit is 0, asked {priority})"))
    assert finding.level == WARN
    assert 'asked 40' in finding.message and 'limits.d/softgrip.conf' in finding.message


def test_realtime_probe_leaves_this_thread_as_it_was():
    before = os.sched_getscheduler(0)
    doctor.check_realtime()
    assert os.sched_getscheduler(0) == before


# 3. domain --------------------------------------------------------------------------------

def test_domain_with_another_suite_fails_naming_its_nodes():
    finding = only(doctor.check_domain(['grasp_load_cell', 'grasp_force_controller'], '42'))
    assert finding.level == FAIL and finding.subject == 'ROS_DOMAIN_ID 42'
    assert 'grasp_load_cell, grasp_force_controller' in finding.message
    assert only(doctor.check_domain([], '42')).level == OK
    alone = only(doctor.check_domain(['fake_rig'], '42'))
    assert alone.level == OK and 'a fake rig runs here' in alone.message


# 4. ports ---------------------------------------------------------------------------------

def test_the_suite_s_nodes_on_this_machine_are_found_by_their_processes_and_domain(tmp_path):
    def process(pid: int, argv: list[str], domain: str | None) -> None:
        folder = tmp_path / str(pid)
        folder.mkdir()
        (folder / 'cmdline').write_bytes(b'\0'.join(a.encode() for a in argv) + b'\0')
        environ = [b'HOME=/root'] + ([f'ROS_DOMAIN_ID={domain}'.encode()] if domain else [])
        (folder / 'environ').write_bytes(b'\0'.join(environ) + b'\0')

    python = '/usr/bin/python3'
    process(10, [python, '-m', 'softgrip_ros.nodes.force_controller', '--ros-args', '-r',
                 '__node:=grasp_force_controller'], '42')
    process(11, [python, '/opt/ros/jazzy/lib/softgrip_ros/load_cell', '--ros-args', '-r',
                 '__node:=push_load_cell', '--params-file', 'x.yaml'], '42')
    process(12, [python, '-m', 'softgrip_ros.nodes.imu_driver'], None)   # domain 0
    process(13, [python, '-m', 'softgrip_ros.cli', 'doctor', '--fake'], '42')
    process(14, [python, '-m', 'softgrip_ros.nodes.fake_rig', '--ros-args', '-r',
                 '__node:=est_rig'], '42')   # a name the suite does not use
    (tmp_path / '15').mkdir()   # gone while it was read
    names = ('fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
             'grasp_force_controller')
    assert doctor.local_suite_nodes('42', names, tmp_path) == ['grasp_force_controller',
                                                               'push_load_cell']
    assert doctor.local_suite_nodes('0', names, tmp_path) == ['imu_driver']
    assert doctor.local_suite_nodes('', names, tmp_path) == ['imu_driver']


def test_on_one_side_of_a_split_the_other_half_is_no_clash_and_discovery_must_leave():
    running = ['imu_driver', 'grasp_force_controller', 'stiffness_estimator']
    assert doctor.clashing(running, 'all') == running
    assert doctor.clashing(running, 'rig') == ['imu_driver', 'grasp_force_controller']
    assert doctor.clashing(running, 'workstation') == ['stiffness_estimator']
    assert doctor.check_discovery('all', {}) == []
    ok = doctor.check_discovery('rig', {'ROS_STATIC_PEERS': '10.0.0.2'})
    assert [f.level for f in ok] == [doctor.OK] and 'static peers 10.0.0.2' in ok[0].message
    refused = doctor.check_discovery('workstation', {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'})
    assert [f.level for f in refused] == [doctor.FAIL]


def test_ports_missing_or_forbidden_fail_with_their_fix(tmp_path):
    checked = doctor.check_ports(
        ports(tmp_path), exists=lambda p: 'motor_push' not in p,
        access=lambda p, mode: 'load_cell_push' not in p)
    by = {f.subject: f for f in checked}
    assert by['motor_push'].level == FAIL and 'does not exist' in by['motor_push'].message
    assert 'udev rules' in by['motor_push'].message
    assert by['load_cell_push'].level == FAIL and 'usermod -aG dialout' in \
        by['load_cell_push'].message
    assert by['motor_grasp'].level == OK and 'imu' not in by   # the IMU is on I2C here
    fake = doctor.check_ports(ports(tmp_path), exists=lambda p: False, fake=True)
    assert all('the fake rig is not running' in f.message for f in fake)


def test_the_processes_that_hold_a_port_are_found(tmp_path):
    port = tmp_path / 'ttyFAKE'
    port.touch()
    assert doctor.port_holders(str(port)) == []
    with open(port) as held:
        assert held and any(h.startswith(f'{os.getpid()} (') for h in
                            doctor.port_holders(str(port)))


# 5. boards --------------------------------------------------------------------------------

@pytest.mark.parametrize('name, data, proto, level, message', [
    ('load_cell_grasp', frames(BEAT, CELL, BEAT, CELL), 'binary', OK, 'firmware 1, 2 HEARTBEATs'),
    ('motor_grasp', frames(BEAT, BEAT), 'binary', OK, 'firmware 1'),
    ('imu', frames(BEAT, IMU), 'binary', OK, 'firmware 1'),
    ('motor_grasp', b'', 'binary', FAIL, 'make flash SKETCH=motor_driver_board'),
    ('load_cell_grasp', bytes(range(256)) * 3, 'binary', FAIL, 'no frame of the protocol'),
    ('motor_push', frames(BEAT, CELL), 'binary', FAIL, 'sends load-cell samples'),
    ('load_cell_push', frames(BEAT, IMU), 'binary', FAIL, 'sends IMU samples'),
    ('load_cell_grasp', frames(CELL, CELL), 'binary', FAIL, 'no HEARTBEAT'),
    ('load_cell_grasp', frames(protocol.Heartbeat(1, 0, 0), CELL), 'binary', FAIL,
     'older than the oldest'),
    ('load_cell_grasp', frames(BEAT, BEAT), 'binary', FAIL, 'no load-cell data'),
    ('load_cell_grasp', frames(protocol.Heartbeat(2, 1, 0), CELL), 'binary', WARN,
     'HEARTBEAT says fault'),
    ('load_cell_push', b'x\n1,2\n3,4\n5,6\n', 'ascii', OK, '3 ASCII lines'),
    ('load_cell_push', frames(BEAT, CELL) * 3, 'ascii', FAIL, 'no ASCII lines'),
])
def test_each_board_is_judged_by_what_it_sends(name, data, proto, level, message):
    finding = doctor.judge_board(name, data, proto, 2.5)
    assert (finding.level, finding.subject) == (level, name)
    assert message in finding.message, finding.message


class Port:
    """A port that gives its bytes once, then nothing."""

    def __init__(self, data: bytes) -> None:
        self.data, self.closed = data, False

    def read(self, size: int) -> bytes:
        data, self.data = self.data[:size], self.data[size:]
        if not data:
            time.sleep(0.01)
        return data

    def close(self) -> None:
        self.closed = True


def test_boards_are_listened_to_and_closed_and_an_unopenable_one_fails(tmp_path):
    opened: dict[str, Port] = {}

    def open_port(path: str) -> Port:
        if 'motor_push' in path:
            raise PermissionError(errno.EACCES, 'Permission denied')
        opened[path] = Port(frames(BEAT, CELL) if 'load_cell' in path else frames(BEAT))
        return opened[path]
    checked = {f.subject: f for f in doctor.check_boards(
        ports(tmp_path, imu={'transport': 'serial', 'port': '/dev/x'}), open_port,
        seconds=0.05, skip=['imu'],
        holders=lambda p: ['4242 (minicom)'] if 'motor_grasp' in p else [])}
    assert set(checked) == {'load_cell_grasp', 'load_cell_push', 'motor_grasp', 'motor_push'}
    # A port another process holds is named, and never opened (an Uno would reset).
    assert checked['motor_grasp'].level == FAIL and 'is open in 4242 (minicom)' in \
        checked['motor_grasp'].message
    assert '/dev/softgrip/motor_grasp' not in opened
    assert checked['motor_push'].level == FAIL and 'Permission denied' in \
        checked['motor_push'].message
    assert checked['load_cell_grasp'].level == OK
    assert all(port.closed for port in opened.values())


# 6. i2c -----------------------------------------------------------------------------------

class Bus:
    def __init__(self, answer) -> None:
        self.answer, self.closed = answer, False

    def read_byte_data(self, address: int, register: int) -> int:
        assert register == 0x75
        if isinstance(self.answer, Exception):
            raise self.answer
        return self.answer

    def close(self) -> None:
        self.closed = True


@pytest.mark.parametrize('exists, bus, level, message', [
    (True, Bus(0x68), OK, 'MPU6050 at 0x68 on /dev/i2c-1'),
    (False, Bus(0x68), FAIL, '/dev/i2c-1 does not exist: enable I2C'),
    (True, PermissionError(errno.EACCES, 'denied'), FAIL, 'groupadd -f i2c; sudo usermod -aG i2c'),
    (True, Bus(OSError(errno.EREMOTEIO, 'Remote I/O error')), FAIL,
     'no answer at 0x68 on /dev/i2c-1 (Remote I/O error): check SDA, SCL'),
    (True, Bus(0x70), FAIL, 'WHO_AM_I at 0x68 is 0x70'),
])
def test_i2c_bus_and_who_am_i(tmp_path, exists, bus, level, message):
    def open_bus(number: int):
        assert number == 1
        if isinstance(bus, Exception):
            raise bus
        return bus
    finding = only(doctor.check_i2c(ports(tmp_path), open_bus, exists=lambda _p: exists))
    assert finding.level == level and message in finding.message, finding.message
    if isinstance(bus, Bus) and exists:
        assert bus.closed


def test_i2c_is_not_checked_for_an_imu_behind_a_board(tmp_path):
    serial = ports(tmp_path, imu={'transport': 'serial', 'port': '/dev/softgrip/imu'})
    assert doctor.check_i2c(serial, lambda n: Bus(0x68)) == []


# 7. calibration ---------------------------------------------------------------------------

def load(kind: str, path: str):
    return load_calibration(path) if kind == 'imu' else load_load_cell_calibration(path)


def test_calibrations_missing_broken_old_or_good(tmp_path):
    save_calibration(ImuCalibration(samples=1000), tmp_path / 'imu.yaml')
    save_calibration(LoadCellCalibration(-35000.0, 20000.0, tared='2026-12-01T10:00:00Z',
                                         spanned='2026-12-01T10:01:00Z'),
                     tmp_path / 'grasp.yaml')
    (tmp_path / 'push.yaml').write_text('softgrip_load_cell_calibration: [1, 2\n')
    old = time.time() - 40 * 86400
    os.utime(tmp_path / 'grasp.yaml', (old, old))
    rig = ports(tmp_path, gyro=str(tmp_path / 'imu.yaml'), grasp=str(tmp_path / 'grasp.yaml'),
                push=str(tmp_path / 'push.yaml'))
    by = {f.subject: f for f in doctor.check_calibrations(rig, load)}
    assert by['imu'].level == OK and 'days old' in by['imu'].message
    assert by['load_cell_grasp'].level == WARN and '40 days old' in \
        by['load_cell_grasp'].message
    assert by['load_cell_push'].level == FAIL and 'calibrate again (softgrip ' \
        'calibrate-sensors --rig' in by['load_cell_push'].message
    (tmp_path / 'imu.yaml').unlink()
    by = {f.subject: f for f in doctor.check_calibrations(rig, load)}
    assert by['imu'].level == FAIL and 'does not exist: calibrate first' in by['imu'].message
    # A tare alone leaves the scale the params file's guess.
    save_calibration(LoadCellCalibration(-35000.0, 20000.0, tared='2026-12-01T10:00:00Z'),
                     tmp_path / 'push.yaml')
    by = {f.subject: f for f in doctor.check_calibrations(rig, load)}
    assert by['load_cell_push'].level == WARN and 'was never spanned' in \
        by['load_cell_push'].message


def test_a_sensor_without_a_calibration_file_warns(tmp_path):
    by = {f.subject: f for f in doctor.check_calibrations(ports(tmp_path), load)}
    assert all(f.level == WARN and 'no calibration_file' in f.message for f in by.values())


# the report -------------------------------------------------------------------------------

def test_the_report_fails_only_for_what_would_stop_a_trial():
    warn = Finding('realtime', 'rtprio', WARN, 'no')
    text, code = doctor.report([Finding('clock', 'monotonic', OK, 'fine'), warn])
    assert code == 0 and text.endswith('0 problem(s) that would stop a trial, 1 warning(s)')
    text, code = doctor.report([warn, Finding('ports', 'imu', FAIL, 'gone')])
    assert code == 1 and 'FAIL  ports       imu              gone' in text
    assert doctor.report([])[1] == 0
