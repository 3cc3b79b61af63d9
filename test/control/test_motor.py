"""The force controller's motor without ROS: newtons to drive, and what each write does."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
import pytest

from softgrip_ros.control.motor import MOTOR_PARAMETERS, Motor, drive_for
from softgrip_ros.devices import protocol
from softgrip_ros.devices.link import LinkState
from softgrip_ros.parameters import defaults


@pytest.mark.parametrize('command, armed, expected', [
    (30.0, True, (0.5, True)),
    (-6.0, True, (-0.1, True)),
    (90.0, True, (1.0, True)),      # beyond full scale: the driver's limit, not more
    (-90.0, True, (-1.0, True)),
    (30.0, False, (0.0, False)),    # unarmed: exactly zero
    (math.nan, True, (0.0, False)),
    (math.inf, True, (0.0, False)),
    (-math.inf, True, (0.0, False)),
])
def test_newtons_become_a_drive_within_one_and_nothing_unarmed_or_non_finite_moves(
        command, armed, expected):
    assert drive_for(command, armed, 60.0) == expected


@given(st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
       st.floats(0.01, 1e4))
def test_every_drive_is_finite_within_one_and_zero_unless_armed(command, armed, full_scale):
    drive, out_armed = drive_for(command, armed, full_scale)
    assert math.isfinite(drive) and -1.0 <= drive <= 1.0
    assert out_armed or drive == 0.0
    assert not out_armed or armed


class FakeLink:
    """Takes the bytes a Motor writes; ``up`` False makes every write fail."""

    def __init__(self) -> None:
        self.up = True
        self.state = LinkState.CONNECTED
        self.written: list[bytes] = []

    def write(self, data: bytes) -> bool:
        if self.up:
            self.written.append(data)
        return self.up


def motor() -> Motor:
    m = Motor('/dev/null-motor', defaults(MOTOR_PARAMETERS), 'test', lambda state: None)
    m.link = FakeLink()
    return m


def test_each_write_is_one_counted_motor_command_with_the_drivers_timeout():
    m = motor()
    assert m.write(30.0, armed=True)
    assert m.write(0.0, armed=False)
    frames = protocol.BinaryParser().feed(b''.join(m.link.written))
    commands = [f.message for f in frames]
    assert commands == [protocol.MotorCommand(0, True, 0.5, 100),
                        protocol.MotorCommand(0, False, 0.0, 100)]
    assert m.commands_written == 2 and m.last_command == commands[-1]
    assert m.values() == {'link': 'connected', 'commands_written': 2, 'write_failures': 0,
                          'acks': 0, 'last_drive': 0.0, 'firmware_version': None,
                          'device_errors': 0, 'last_device_error': ''}


def test_the_boards_acks_heartbeats_and_errors_are_counted_and_an_old_firmware_told():
    m = motor()
    told: list[str] = []
    m.device.warn = told.append
    stream = b''.join(protocol.encode(message, seq, 0) for seq, message in enumerate((
        protocol.Heartbeat(protocol.Heartbeat.STATE_BOOT, 0, 0),
        protocol.MotorAck(0, 1, protocol.MotorAck.STATUS_OK, 0.5),
        protocol.ErrorReport(3, 1),
        protocol.MotorAck(0, 2, protocol.MotorAck.STATUS_TIMEOUT_ZEROED, 0.0))))
    m._on_acks(protocol.BinaryParser().feed(stream), 0)
    values = m.values()
    assert (values['acks'], values['firmware_version'], values['device_errors']) == (2, 0, 1)
    assert 'unknown motor' in values['last_device_error']
    assert len(told) == 1 and 'firmware version 0' in told[0]


def test_an_armed_command_that_did_not_go_out_is_a_lost_link_an_unarmed_one_is_not():
    m = motor()
    m.link.up = False
    assert not m.write(30.0, armed=True)     # the caller stops the loop on this
    assert m.write(0.0, armed=False)         # a zero that failed: counted only
    assert m.write(math.nan, armed=True)     # written as a zero, unarmed: the same
    assert m.write_failures == 3 and m.commands_written == 0


def test_acknowledgements_are_counted():
    m = motor()
    ack = protocol.BinaryParser().feed(protocol.encode(protocol.MotorAck(0, 1, 0, 0.5), 1, 0))
    m._on_acks(ack, 0)
    assert m.acks == 1
