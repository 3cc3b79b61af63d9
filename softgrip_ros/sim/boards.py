"""The rig's microcontroller boards as the fake rig emulates them, speaking docs/PROTOCOL.md.

A board turns emulated sensor samples into frames (or ASCII lines) with its own sequence number
and device clock, and takes commands from the bytes the host sends. Three kinds, one serial
port each (as separate USB CDC interfaces or boards would be):

* :class:`LoadCellBoard`: two HX711 amplifiers read in lockstep at 10 or 80 samples/s, one
  LOAD_CELL frame (or line) per conversion pair;
* :class:`MotorBoard`: the two linear-motor drivers; each MOTOR_COMMAND is acknowledged, and a
  driver zeroes its motor on its own when no command arrives for its timeout, as the real
  firmware must;
* :class:`ImuBoard`: reads the MPU6050 emulator over its I2C interface at the chip's sample
  rate and forwards the 14 data bytes as IMU_RAW frames.

Each also sends a HEARTBEAT at 10 Hz. Faults for the fault-injection matrix: garbage bytes,
a bit flipped in the next frame, a bad CRC on the next frame, and a non-finite value in the
next motor acknowledgement. Pure Python: bytes in, bytes out; sim/pty.py puts them on a port.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import struct

import numpy as np

from softgrip_ros.devices import mpu6050_registers as reg
from softgrip_ros.devices import protocol
from softgrip_ros.errors import ConfigError, DeviceError
from softgrip_ros.sim.mpu6050 import Mpu6050Emulator

HEARTBEAT_PERIOD = 0.1  # s
FIRMWARE_VERSION = 1


@dataclass
class Hx711Channel:
    """One load cell through an HX711 at gain 128: counts = offset + scale * F + noise + drift."""

    offset: float
    counts_per_newton: float
    noise_counts: float
    drift_counts_per_s: float

    def counts(self, force: float, t: float, rng: np.random.Generator) -> int:
        """Return one 24-bit conversion of ``force`` (N) at time ``t`` (s)."""
        value = (self.offset + self.counts_per_newton * force + self.drift_counts_per_s * t
                 + rng.normal(0.0, self.noise_counts))
        return int(min(max(round(value), protocol.LoadCellRaw.MIN_COUNT),
                       protocol.LoadCellRaw.MAX_COUNT))


class _Board:
    """Sequence numbers, the device clock, outgoing bytes, heartbeats and injected faults."""

    def __init__(self, seed: int, boot_offset_us: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self._seq = 0
        self._boot_offset_us = boot_offset_us
        #: Seconds of simulation a stalled fake rig skipped: a real board's clock runs on
        #: through a host's stall, so its micros() keep the wall clock's pace.
        self.skipped_s = 0.0
        self._output = bytearray()
        self._next_heartbeat = 0.0
        self._flip_next = False
        self._bad_crc_next = False
        self.frames_sent = 0

    def device_time_us(self, t: float) -> int:
        """Return the board's micros() at simulation time ``t``."""
        return (round((t + self.skipped_s) * 1e6) + self._boot_offset_us) % protocol.TIME_MODULO

    def send(self, message: protocol.Message, t: float) -> None:
        """Queue one frame, applying any fault injected for it."""
        frame = protocol.encode(message, self._seq, self.device_time_us(t))
        self._seq = (self._seq + 1) % protocol.SEQ_MODULO
        if self._bad_crc_next or self._flip_next:
            frame = self._corrupt(frame)
        self._output += frame
        self.frames_sent += 1

    def _corrupt(self, frame: bytes) -> bytes:
        damaged = bytearray(frame)
        if self._bad_crc_next:
            damaged[-1] ^= 0xFF
            self._bad_crc_next = False
        if self._flip_next:
            bit = int(self.rng.integers(16, 8 * len(damaged)))
            damaged[bit // 8] ^= 1 << (bit % 8)
            self._flip_next = False
        return bytes(damaged)

    def send_payload(self, kind: int, payload: bytes, t: float) -> None:
        """Queue a frame from payload bytes as they are (no message checks: the raw path)."""
        self._output += protocol.encode_payload(kind, payload, self._seq, self.device_time_us(t))
        self._seq = (self._seq + 1) % protocol.SEQ_MODULO
        self.frames_sent += 1

    def send_line(self, text: str) -> None:
        """Queue one ASCII line."""
        self._output += text.encode('ascii') + b'\n'
        self.frames_sent += 1

    def heartbeat(self, t: float) -> None:
        """Send a heartbeat when one is due."""
        if t + 1e-12 >= self._next_heartbeat:
            self._next_heartbeat = t + HEARTBEAT_PERIOD
            self.send(protocol.Heartbeat(protocol.Heartbeat.STATE_RUNNING, FIRMWARE_VERSION, 0),
                      t)

    def take_output(self) -> bytes:
        """Return and clear the bytes waiting to go to the host."""
        data = bytes(self._output)
        self._output.clear()
        return data

    def inject_garbage(self, count: int) -> None:
        """Send ``count`` random bytes now."""
        self._output += self.rng.integers(0, 256, count, dtype=np.uint8).tobytes()

    def flip_next_frame(self) -> None:
        """Flip one random bit (past the sync bytes) in the next frame."""
        self._flip_next = True

    def corrupt_next_crc(self) -> None:
        """Give the next frame a wrong CRC."""
        self._bad_crc_next = True


class LoadCellBoard(_Board):
    """HX711s read in lockstep (the fake rig gives each cell a board); see the module docstring.

    ``saturated`` is a fault: every conversion reads the HX711's full-scale code (0x7FFFFF), as
    an overloaded or disconnected bridge does.
    """

    def __init__(self, channels: tuple[Hx711Channel, ...], rate_hz: float = 80.0,
                 protocol_name: str = 'binary', ascii_timestamp: bool = True,
                 seed: int = 0, boot_offset_us: int = 0) -> None:
        super().__init__(seed, boot_offset_us)
        if rate_hz not in (10.0, 80.0):
            raise ConfigError(f'an HX711 converts at 10 or 80 samples/s, got {rate_hz!r}')
        if protocol_name not in protocol.PROTOCOLS:
            raise ConfigError(f'protocol must be one of {protocol.PROTOCOLS}, got '
                              f'{protocol_name!r}')
        self.channels = channels
        self.period = 1.0 / rate_hz
        self.protocol = protocol_name
        self.ascii_timestamp = ascii_timestamp
        self.stuck = False
        self.saturated = False
        self._next = 0.0
        self._last_counts: tuple[int, ...] | None = None

    def feed(self, t: float, forces: tuple[float, ...]) -> None:
        """Advance to ``t`` with the true force on each cell (N); convert when one is due."""
        if t + 1e-12 < self._next:
            return
        self._next += self.period
        if self._next < t:
            self._next = t + self.period
        if self.saturated:
            counts = (protocol.LoadCellRaw.MAX_COUNT,) * len(self.channels)
        elif self.stuck and self._last_counts is not None:
            counts = self._last_counts
        else:
            counts = tuple(ch.counts(f, t, self.rng) for ch, f in zip(self.channels, forces))
            self._last_counts = counts
        if self.protocol == 'binary':
            self.send(protocol.LoadCellRaw(counts), t)
            self.heartbeat(t)
        else:
            fields = [str(c) for c in counts]
            if self.ascii_timestamp:
                fields.insert(0, str(self.device_time_us(t)))
            self.send_line(','.join(fields))


class MotorDriverEmulator:
    """One linear-motor driver: applies a finite, in-range drive only while commands keep coming.

    A command that is not armed, not finite or out of [-1, 1] is taken as zero; after
    ``timeout_s`` without a command the drive falls to zero by itself.
    """

    def __init__(self, timeout_s: float) -> None:
        if not 0.0 < timeout_s <= 5.0:
            raise ConfigError(f'command timeout must be in (0, 5] s, got {timeout_s!r}')
        self.timeout_s = timeout_s
        self._timeout = timeout_s
        self._drive = 0.0
        self._last_command: float | None = None
        self.last_message: protocol.MotorCommand | None = None
        self.timeouts = 0

    def command(self, message: protocol.MotorCommand, t: float) -> int:
        """Take a command at ``t``; return the acknowledgement's status.

        The command's own timeout applies when it is shorter than the driver's.
        """
        self._last_command = t
        self.last_message = message  # what the host said last: a test of the exit zero reads it
        self._timeout = min(self.timeout_s, message.timeout_ms / 1000.0) \
            if message.timeout_ms > 0 else self.timeout_s
        drive = message.drive if message.armed else 0.0
        if not (math.isfinite(drive) and -1.0 <= drive <= 1.0):
            self._drive = 0.0
            return protocol.MotorAck.STATUS_LIMITED
        self._drive = drive
        return protocol.MotorAck.STATUS_OK

    def drive(self, t: float) -> float:
        """Return the drive applied at ``t``."""
        if self._last_command is None:
            return 0.0
        if t - self._last_command > self._timeout:
            if self._drive != 0.0:
                self.timeouts += 1
            self._drive = 0.0
        return self._drive


class MotorBoard(_Board):
    """Motor drivers behind one port (the fake rig gives each motor its own board, motor 0).

    Commands in, acknowledgements out; a command for a motor the board does not have is
    answered with ERROR code 3.
    """

    def __init__(self, timeouts_s: tuple[float, ...], seed: int = 0,
                 boot_offset_us: int = 0) -> None:
        super().__init__(seed, boot_offset_us)
        self.drivers = tuple(MotorDriverEmulator(timeout) for timeout in timeouts_s)
        self._parser = protocol.BinaryParser()
        self._nan_next = False

    @property
    def parser_stats(self) -> protocol.ParserStats:
        """Return what the board's own parser dropped (bad commands from the host)."""
        return self._parser.stats

    def receive(self, data: bytes, t: float) -> None:
        """Take bytes from the host: commands for known motors are applied and acknowledged."""
        for frame in self._parser.feed(data):
            message = frame.message
            if not isinstance(message, protocol.MotorCommand):
                continue
            if message.motor >= len(self.drivers):
                self.send(protocol.ErrorReport(3, message.motor), t)
                continue
            status = self.drivers[message.motor].command(message, t)
            applied = self.drivers[message.motor].drive(t)
            if self._nan_next:
                applied, self._nan_next = math.nan, False
                # Bypass pack's checks: the fault is a device that sends garbage values.
                payload = struct.pack('<BHBf', message.motor, frame.seq, status, applied)
                self.send_payload(protocol.MotorAck.TYPE, payload, t)
                continue
            self.send(protocol.MotorAck(message.motor, frame.seq, status, applied), t)

    def drives(self, t: float) -> tuple[float, ...]:
        """Return each motor's applied drive at ``t``."""
        return tuple(driver.drive(t) for driver in self.drivers)

    def tick(self, t: float) -> None:
        """Periodic work: the heartbeat."""
        self.heartbeat(t)

    def send_non_finite_next_ack(self) -> None:
        """Put a NaN into the next acknowledgement's applied drive."""
        self._nan_next = True


class ImuBoard(_Board):
    """A microcontroller forwarding the MPU6050's data registers as IMU_RAW frames."""

    def __init__(self, chip: Mpu6050Emulator, seed: int = 0, boot_offset_us: int = 0) -> None:
        super().__init__(seed, boot_offset_us)
        self.chip = chip
        self.i2c_errors = 0
        self._configured = False

    def configure(self, dlpf_cfg: int = 3, smplrt_div: int = 0, gyro_fs: int = 0,
                  accel_fs: int = 0) -> None:
        """Wake the chip and set its filter, rate and ranges, as the firmware does at boot."""
        self.chip.write_byte(reg.PWR_MGMT_1, 0x01)
        self.chip.write_byte(reg.CONFIG, dlpf_cfg)
        self.chip.write_byte(reg.SMPLRT_DIV, smplrt_div)
        self.chip.write_byte(reg.GYRO_CONFIG, gyro_fs << 3)
        self.chip.write_byte(reg.ACCEL_CONFIG, accel_fs << 3)
        self._configured = True

    def feed(self, t: float, specific_force: np.ndarray, angular_rate: np.ndarray) -> None:
        """Advance the chip; forward a sample when it has a new one."""
        if not self._configured:
            try:
                self.configure()
            except DeviceError:
                # The bus failed while the firmware set the chip up: report it, try again on
                # the next tick, as firmware that survives motor noise on its wires must.
                self.i2c_errors += 1
                self.send(protocol.ErrorReport(1, self.i2c_errors & 0xFFFF), t)
                return
        if self.chip.feed(t, specific_force, angular_rate):
            try:
                data = self.chip.read_block(reg.ACCEL_XOUT_H, reg.DATA_LENGTH)
            except DeviceError:
                self.i2c_errors += 1
                self.send(protocol.ErrorReport(1, self.i2c_errors & 0xFFFF), t)
                return
            # The chip's 14 data bytes are IMU_RAW's payload as they are: no decode and encode.
            self.send_payload(protocol.ImuRaw.TYPE, data, t)
        self.heartbeat(t)
