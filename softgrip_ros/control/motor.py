"""A force controller's motor: one MOTOR_COMMAND a step through its link, acknowledgements counted.

:class:`Motor` opens the driver board's serial port as a device link (reopened with backoff
after a loss), writes each of the loop's commands as a drive in [-1, 1] (:func:`drive_for`:
exactly zero and unarmed unless armed and finite), and counts what the driver sends back. Its
parameters are :data:`MOTOR_PARAMETERS`. Pure Python (no rclpy): the force-controller node
owns one, and the loop thread writes through it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import math
from typing import Any

from softgrip_ros.devices import protocol
from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.reader import StreamReader
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.parameters import Param

#: The motor's part of the force controller's parameters.
MOTOR_PARAMETERS = (
    Param('motor_port', 'fake_rig:motor_grasp', "the motor driver's serial device; "
          "fake_rig:<name> is the fake rig's port", read_only=True),
    Param('baud', 500000, 'serial baud rate (our firmware: 500000)', low=9600, high=4_000_000,
          read_only=True),
    Param('motor_id', 0, 'the motor number on its driver board', low=0, high=255,
          read_only=True),
    Param('command_timeout_ms', 100, 'the driver zeroes the motor after this long without a '
          'command, ms', low=5, high=1000, read_only=True),
    Param('newtons_per_unit', 60.0, "the motor's force at full drive (1.0), N", low=0.01,
          high=1e4, read_only=True),
)
#: s the acknowledgement reader waits after each read (a few hundred bytes at 500 Hz).
ACK_READ_PAUSE = 0.02


def drive_for(command_n: float, armed: bool, newtons_per_unit: float) -> tuple[float, bool]:
    """Return the driver's (drive, armed) for a command of ``command_n`` newtons.

    Nothing unarmed and nothing non-finite moves a motor: either gives exactly (0.0, False).
    The drive is clamped to the driver's [-1, 1] whatever the output limits allow.
    """
    drive = command_n / newtons_per_unit
    if not (armed and math.isfinite(drive)):
        return 0.0, False
    return min(max(drive, -1.0), 1.0), True


class Motor:
    """One motor on its driver board, at ``port`` (resolved); see the module docstring.

    ``on_state`` hears the link connect and disconnect (from the thread that noticed).
    """

    def __init__(self, port: str, values: Mapping[str, Any], name: str,
                 on_state: Callable[[LinkState], None]) -> None:
        self.port = port
        self.motor_id = values['motor_id']
        self.command_timeout_ms = values['command_timeout_ms']
        self.newtons_per_unit = values['newtons_per_unit']
        self.commands_written = 0
        self.write_failures = 0
        self.acks = 0
        #: The board's heartbeats and error reports (set its ``warn`` to hear an old firmware).
        self.device = protocol.DecoderStats()
        self.last_command = protocol.MotorCommand(self.motor_id, False, 0.0,
                                                  self.command_timeout_ms)
        # A short write timeout: a driver that stops reading must not stall the loop thread
        # for a second (the link then drops, and the loop trips: the motor's own timeout
        # zeroes it).
        baud = values['baud']
        self.link = DeviceLink(lambda: SerialPort(port, baud, timeout=0.05, write_timeout=0.05),
                               backoff=Backoff(initial=0.1, factor=2.0, cap=2.0),
                               on_state=on_state)
        # The acknowledgements are only counted: read in batches (ACK_READ_PAUSE), not woken
        # for each of the 500 a second.
        self.reader = StreamReader(self.link, protocol.BinaryParser(), self._on_acks,
                                   name=f'{name}-acks', pause=ACK_READ_PAUSE)

    def _on_acks(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        for frame in frames:
            if isinstance(frame.message, protocol.MotorAck):
                self.acks += 1
            elif frame.message is not None:
                self.device.note(frame.message)

    def write(self, command_n: float, armed: bool) -> bool:
        """Write one command of ``command_n`` N; return False when an armed one did not go out.

        An armed command that failed is a lost link for the caller: the loop must stop.
        """
        drive, armed = drive_for(command_n, armed, self.newtons_per_unit)
        message = protocol.MotorCommand(self.motor_id, armed, drive, self.command_timeout_ms)
        if self.link.write(protocol.encode(message, self.commands_written, 0)):
            self.commands_written += 1
            self.last_command = message
            return True
        self.write_failures += 1
        return not armed

    def values(self) -> dict[str, object]:
        """Return the link's and the commands' counts for diagnostics."""
        return {'link': self.link.state.value, 'commands_written': self.commands_written,
                'write_failures': self.write_failures, 'acks': self.acks,
                'last_drive': self.last_command.drive, **self.device.board_values()}

    def close(self) -> None:
        """Stop the acknowledgement reader and close the link."""
        self.reader.stop()
        self.link.close()
