"""The wire protocol between the computer and the rig's microcontroller (docs/PROTOCOL.md).

Two formats, one interface: :class:`BinaryParser` reads our framed binary protocol (version 1),
:class:`AsciiParser` reads comma-separated integer lines that a five-line Arduino sketch can
print. Both are incremental (any split of the byte stream gives the same frames), resynchronise
after garbage, and drop and count what is bad instead of turning it into a value. Which one a
port speaks is a parameter: :func:`make_parser`.

Binary frame, little-endian::

    offset  size  field
    0       2     sync bytes 0xA5 0x5A
    2       1     protocol version (1)
    3       1     message type
    4       2     sequence number, uint16, +1 per frame sent (wraps)
    6       4     device time, microseconds since boot, uint32 (wraps after 71.6 minutes)
    10      1     payload length N, 0..64
    11      N     payload
    11 + N  2     CRC-16/CCITT-FALSE of bytes 2 .. 10 + N (version through payload)
"""

from __future__ import annotations

import binascii
from collections.abc import Callable
from dataclasses import dataclass, field, fields
import math
import re
import struct
from typing import NamedTuple, Protocol

from softgrip_ros.errors import ConfigError

SYNC = b'\xa5\x5a'
VERSION = 1
HEADER = struct.Struct('<BBHIB')  # version, type, seq, device time, payload length
HEADER_SIZE = len(SYNC) + HEADER.size  # 11
CRC = struct.Struct('<H')
OVERHEAD = HEADER_SIZE + CRC.size  # 13
MAX_PAYLOAD = 64
MAX_FRAME = OVERHEAD + MAX_PAYLOAD
#: ERROR codes (docs/PROTOCOL.md), as diagnostics name them.
ERROR_CODES = {1: 'I2C failure', 2: 'HX711 stopped converting', 3: 'command for an unknown motor',
               4: 'frames rejected', 5: 'reset by its watchdog'}
#: The oldest board firmware (its HEARTBEAT's version) these drivers support.
OLDEST_FIRMWARE = 1
CRC_INIT = 0xFFFF
SEQ_MODULO = 1 << 16
#: A sequence number at most this far behind the last is a replay; further back, a restart.
REPLAY_WINDOW = 256
TIME_MODULO = 1 << 32
#: A device time under this (its first second since boot) after one past it: the board rebooted.
BOOT_WINDOW_US = 1_000_000


def crc16(data: bytes) -> int:
    """Return CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    The standard library computes it in C: binascii.crc_hqx is this CRC given init 0xFFFF.
    """
    return binascii.crc_hqx(data, CRC_INIT)


class ImuRaw(NamedTuple):
    """The MPU6050's 14 data registers 0x3B..0x48 as signed counts (big-endian on the wire)."""

    accel: tuple[int, int, int]
    temperature: int
    gyro: tuple[int, int, int]

    TYPE = 0x01
    _LAYOUT = struct.Struct('>7h')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return self._LAYOUT.pack(*self.accel, self.temperature, *self.gyro)

    @classmethod
    def unpack(cls, payload: bytes) -> ImuRaw | None:
        """Return the message, or None when the payload is not this message."""
        if len(payload) != cls._LAYOUT.size:
            return None
        ax, ay, az, t, gx, gy, gz = cls._LAYOUT.unpack(payload)
        return cls((ax, ay, az), t, (gx, gy, gz))


class LoadCellRaw(NamedTuple):
    """Raw HX711 conversions: signed 24-bit counts, one per channel (1 to 8 channels)."""

    counts: tuple[int, ...]

    TYPE = 0x02
    MAX_CHANNELS = 8
    MIN_COUNT = -(1 << 23)
    MAX_COUNT = (1 << 23) - 1

    def pack(self) -> bytes:
        """Return the payload bytes: channel count, then an int32 per channel."""
        if not 1 <= len(self.counts) <= self.MAX_CHANNELS or not all(
                self.MIN_COUNT <= c <= self.MAX_COUNT for c in self.counts):
            raise ConfigError(f'a load-cell frame carries 1..8 counts of 24 bits, got '
                              f'{self.counts!r}')
        return struct.pack(f'<B{len(self.counts)}i', len(self.counts), *self.counts)

    @classmethod
    def unpack(cls, payload: bytes) -> LoadCellRaw | None:
        """Return the message, or None when the payload is not this message."""
        if not payload:
            return None
        channels = payload[0]
        if not 1 <= channels <= cls.MAX_CHANNELS or len(payload) != 1 + 4 * channels:
            return None
        counts = struct.unpack_from(f'<{channels}i', payload, 1)
        if not all(cls.MIN_COUNT <= c <= cls.MAX_COUNT for c in counts):
            return None
        return cls(counts)


class MotorCommand(NamedTuple):
    """Host to device: drive one motor; the firmware zeroes it after timeout_ms without one."""

    motor: int
    armed: bool
    drive: float
    timeout_ms: int

    TYPE = 0x10
    _LAYOUT = struct.Struct('<BBfH')

    def pack(self) -> bytes:
        """Return the payload bytes; a non-finite or out-of-range drive is refused."""
        if not (math.isfinite(self.drive) and -1.0 <= self.drive <= 1.0):
            raise ConfigError(f'motor drive must be finite and in [-1, 1], got {self.drive!r}')
        return self._LAYOUT.pack(self.motor, 1 if self.armed else 0, self.drive, self.timeout_ms)

    @classmethod
    def unpack(cls, payload: bytes) -> MotorCommand | None:
        """Return the message, or None when the payload is not this message."""
        if len(payload) != cls._LAYOUT.size:
            return None
        motor, flags, drive, timeout_ms = cls._LAYOUT.unpack(payload)
        if flags > 1 or not (math.isfinite(drive) and -1.0 <= drive <= 1.0):
            return None
        return cls(motor, bool(flags), drive, timeout_ms)


class MotorAck(NamedTuple):
    """Device to host: what a motor driver did with the command of sequence number ``acked``."""

    motor: int
    acked: int
    status: int
    applied: float

    TYPE = 0x11
    STATUS_OK = 0
    STATUS_TIMEOUT_ZEROED = 1
    STATUS_FAULT = 2
    STATUS_LIMITED = 3
    _LAYOUT = struct.Struct('<BHBf')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        if self.status > self.STATUS_LIMITED or not math.isfinite(self.applied):
            raise ConfigError(f'not a valid acknowledgement: {self!r}')
        return self._LAYOUT.pack(self.motor, self.acked, self.status, self.applied)

    @classmethod
    def unpack(cls, payload: bytes) -> MotorAck | None:
        """Return the message, or None when the payload is not this message."""
        if len(payload) != cls._LAYOUT.size:
            return None
        motor, acked, status, applied = cls._LAYOUT.unpack(payload)
        if status > cls.STATUS_LIMITED or not math.isfinite(applied):
            return None
        return cls(motor, acked, status, applied)


class Heartbeat(NamedTuple):
    """Device to host, about 10 Hz: device state, firmware version, frames it had to drop."""

    state: int
    firmware_version: int
    device_dropped: int

    TYPE = 0x20
    STATE_BOOT = 0
    STATE_RUNNING = 1
    STATE_FAULT = 2
    _LAYOUT = struct.Struct('<BHI')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        if self.state > self.STATE_FAULT:
            raise ConfigError(f'heartbeat state must be 0..2, got {self.state!r}')
        return self._LAYOUT.pack(self.state, self.firmware_version, self.device_dropped)

    @classmethod
    def unpack(cls, payload: bytes) -> Heartbeat | None:
        """Return the message, or None when the payload is not this message."""
        if len(payload) != cls._LAYOUT.size:
            return None
        state, version, dropped = cls._LAYOUT.unpack(payload)
        if state > cls.STATE_FAULT:
            return None
        return cls(state, version, dropped)


class ErrorReport(NamedTuple):
    """Device to host: an error code (docs/PROTOCOL.md lists them) and a 16-bit detail."""

    code: int
    detail: int

    TYPE = 0x7E
    _LAYOUT = struct.Struct('<BH')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return self._LAYOUT.pack(self.code, self.detail)

    @classmethod
    def unpack(cls, payload: bytes) -> ErrorReport | None:
        """Return the message, or None when the payload is not this message."""
        if len(payload) != cls._LAYOUT.size:
            return None
        return cls(*cls._LAYOUT.unpack(payload))


Message = ImuRaw | LoadCellRaw | MotorCommand | MotorAck | Heartbeat | ErrorReport
MESSAGE_TYPES: dict[int, type] = {
    cls.TYPE: cls for cls in (ImuRaw, LoadCellRaw, MotorCommand, MotorAck, Heartbeat,
                              ErrorReport)}


class Frame(NamedTuple):
    """One decoded message. ``seq`` and ``device_time_us`` are None where the format has none."""

    message: Message
    seq: int | None
    device_time_us: int | None


def encode(message: Message, seq: int, device_time_us: int) -> bytes:
    """Return the binary frame of a message."""
    try:
        payload = message.pack()
    except struct.error as exc:
        # A field out of its wire range (a motor id of 256, say): the caller's mistake.
        raise ConfigError(f'{type(message).__name__} does not fit the wire format: {exc}') \
            from None
    return encode_payload(message.TYPE, payload, seq, device_time_us)


def encode_payload(kind: int, payload: bytes, seq: int, device_time_us: int) -> bytes:
    """Return the binary frame of a payload as it is: no message checks (the raw path)."""
    if len(payload) > MAX_PAYLOAD:
        raise ConfigError(f'payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}')
    body = HEADER.pack(VERSION, kind, seq % SEQ_MODULO, device_time_us % TIME_MODULO,
                       len(payload)) + payload
    return SYNC + body + CRC.pack(crc16(body))


@dataclass
class ParserStats:
    """What a parser has seen and dropped; every field is a running count."""

    frames: int = 0
    garbage_bytes: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    bad_value: int = 0
    duplicates: int = 0
    sequence_gaps: int = 0
    lost_frames: int = 0
    oversize: int = 0
    restarts: int = 0

    @property
    def dropped(self) -> int:
        """Return the number of frames or lines dropped for any reason."""
        return (self.bad_crc + self.bad_length + self.bad_version + self.unknown_type
                + self.bad_value + self.duplicates + self.oversize)

    def as_dict(self) -> dict[str, int]:
        """Return the counters by name, for diagnostics."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class DecoderStats:
    """What a driver's decoder saw in its frames besides its samples; running counts.

    ``warn``, when set, hears one line each time a board's heartbeats show a firmware version
    older than :data:`OLDEST_FIRMWARE` (from the reader thread).
    """

    samples: int = 0
    heartbeats: int = 0
    device_errors: int = 0
    missing_channel: int = 0
    last_device_error: str = ''
    firmware_version: int | None = None
    warn: Callable[[str], None] | None = field(default=None, repr=False, compare=False)

    def note(self, message: Message) -> None:
        """Count a frame that is not a sample: a heartbeat or the device's error report."""
        if isinstance(message, ErrorReport):
            self.device_errors += 1
            what = ERROR_CODES.get(message.code, 'unknown code')
            self.last_device_error = (f'device error code {message.code} ({what}), '
                                      f'detail {message.detail}')
        elif isinstance(message, Heartbeat):
            self.heartbeats += 1
            if message.firmware_version != self.firmware_version:
                self.firmware_version = message.firmware_version
                line = firmware_warning(message.firmware_version)
                if line and self.warn is not None:
                    self.warn(line)

    def board_values(self) -> dict[str, object]:
        """Return what the board itself reported, for a driver's diagnostics."""
        return {'device_errors': self.device_errors,
                'last_device_error': self.last_device_error,
                'firmware_version': self.firmware_version}


def firmware_warning(version: int) -> str | None:
    """Return the one line that says a board's firmware ``version`` is too old, or None."""
    if version >= OLDEST_FIRMWARE:
        return None
    return (f'the board runs firmware version {version}, older than the oldest these drivers '
            f'support ({OLDEST_FIRMWARE}): flash it again from firmware/ (docs/FIRMWARE.md)')


class BootWatch:
    """Tells from a board's heartbeats when it has booted again (state BOOT after another)."""

    def __init__(self) -> None:
        self._state: int | None = None

    def rebooted(self, message: Message) -> bool:
        """Return whether ``message`` is a BOOT heartbeat that follows none (or another state)."""
        if not isinstance(message, Heartbeat):
            return False
        before, self._state = self._state, message.state
        return message.state == Heartbeat.STATE_BOOT and before != Heartbeat.STATE_BOOT


class StreamParser(Protocol):
    """What every parser offers: feed bytes, get frames; counters; a reset on reconnection."""

    stats: ParserStats

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes and return the complete frames they finish."""

    def reset(self) -> None:
        """Forget partial input and sequence state (after a reconnection)."""


class _SequenceTracker:
    """Counts gaps and drops duplicates or stale frames in a uint16 sequence."""

    def __init__(self, stats: ParserStats) -> None:
        self._stats = stats
        self.last: int | None = None
        self._last_time: int | None = None

    def accept(self, seq: int, device_time_us: int, booted: bool = False) -> bool:
        if self.last is None:
            self.last, self._last_time = seq, device_time_us
            return True
        step = (seq - self.last) % SEQ_MODULO
        behind = step == 0 or step >= SEQ_MODULO // 2
        back = device_time_us < self._last_time
        if behind and back and (booted or device_time_us < BOOT_WINDOW_US <= self._last_time):
            # A number behind, from a board that says it has just booted (its BOOT heartbeat,
            # or its clock back in its first second): a reboot before its count passed the
            # replay window, not a replay. Followed from here.
            self._stats.restarts += 1
            self.last, self._last_time = seq, device_time_us
            return True
        if step == 0 or step >= SEQ_MODULO - REPLAY_WINDOW:
            # The same frame again, or one from just behind: a replay, never a new value.
            self._stats.duplicates += 1
            return False
        if step >= SEQ_MODULO // 2:
            # Far behind: the sender restarted (a rebooted board, a restarted driver) without
            # the link dropping. Start the count again from here rather than drop its frames.
            self._stats.restarts += 1
            self.last, self._last_time = seq, device_time_us
            return True
        if step > 1:
            # Frames were lost on the way; this one is intact and is kept.
            self._stats.sequence_gaps += 1
            self._stats.lost_frames += step - 1
        self.last, self._last_time = seq, device_time_us
        return True


class BinaryParser:
    """Incremental parser of the binary protocol; see the module docstring for the frame."""

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._buffer = bytearray()
        self._sequence = _SequenceTracker(self.stats)

    def reset(self) -> None:
        """Forget partial input and sequence state (after a reconnection)."""
        self._buffer.clear()
        self._sequence.last = None

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes and return the complete, valid frames they finish."""
        buf = self._buffer
        buf += data
        frames: list[Frame] = []
        stats = self.stats
        pos = 0
        size = len(buf)
        while True:
            start = buf.find(SYNC, pos)
            if start < 0:
                # Keep a trailing first sync byte: its partner may be in the next chunk.
                keep = 1 if size > pos and buf[-1] == SYNC[0] else 0
                stats.garbage_bytes += size - pos - keep
                pos = size - keep
                break
            stats.garbage_bytes += start - pos
            pos = start
            if size - start < HEADER_SIZE:
                break
            version, kind, seq, device_time, length = HEADER.unpack_from(buf, start + 2)
            if length > MAX_PAYLOAD:
                stats.bad_length += 1
                pos = start + 1  # a false sync, or a corrupt header: look again one byte on
                continue
            end = start + OVERHEAD + length
            if size < end:
                break
            (crc,) = CRC.unpack_from(buf, end - 2)
            if crc != crc16(bytes(buf[start + 2:end - 2])):
                stats.bad_crc += 1
                pos = start + 1
                continue
            # From here the frame's bounds are trusted: whatever is wrong skips it whole.
            pos = end
            if version != VERSION:
                stats.bad_version += 1
                continue
            cls = MESSAGE_TYPES.get(kind)
            if cls is None:
                stats.unknown_type += 1
                continue
            message = cls.unpack(bytes(buf[start + HEADER_SIZE:end - 2]))
            if message is None:
                stats.bad_value += 1
                continue
            booted = (isinstance(message, Heartbeat)
                      and message.state == Heartbeat.STATE_BOOT)
            if not self._sequence.accept(seq, device_time, booted):
                continue
            stats.frames += 1
            frames.append(Frame(message, seq, device_time))
        del buf[:pos]
        return frames


_ASCII_LINE = re.compile(rb'-?[0-9]+(?:,-?[0-9]+)*')

#: What an ASCII line carries, by the ``ascii_kind`` parameter.
ASCII_KINDS = ('imu', 'load_cell')


class AsciiParser:
    """Incremental parser of comma-separated integer lines.

    ``kind`` 'imu': ax,ay,az,temp,gx,gy,gz (MPU6050 counts); 'load_cell': one HX711 count per
    channel (``channels`` of them). With ``timestamp`` the line starts with the device time in
    microseconds (wrapping at 2^32, as Arduino's micros()). Lines longer than ``max_line`` bytes
    are dropped whole; CR before LF is accepted; blank lines are ignored.
    """

    def __init__(self, kind: str, channels: int = 2, timestamp: bool = False,
                 max_line: int = 128) -> None:
        if kind not in ASCII_KINDS:
            raise ConfigError(f'ascii kind must be one of {ASCII_KINDS}, got {kind!r}')
        if kind == 'load_cell' and not 1 <= channels <= LoadCellRaw.MAX_CHANNELS:
            raise ConfigError(f'load-cell channels must be 1..8, got {channels!r}')
        self.stats = ParserStats()
        self._kind = kind
        self._values = 7 if kind == 'imu' else channels
        self._timestamp = timestamp
        self._max_line = max_line
        self._buffer = bytearray()
        self._discarding = False

    def reset(self) -> None:
        """Forget a partial line (after a reconnection)."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes and return a frame per complete, valid line."""
        buf = self._buffer
        buf += data
        frames = []
        pos = 0
        while True:
            newline = buf.find(b'\n', pos)
            if newline < 0:
                if len(buf) - pos > self._max_line:
                    if not self._discarding:
                        self.stats.oversize += 1
                    self._discarding = True
                    pos = len(buf)
                break
            line = bytes(buf[pos:newline])
            pos = newline + 1
            if self._discarding:
                self._discarding = False  # the tail of an oversized line
                continue
            if len(line) > self._max_line:
                self.stats.oversize += 1
                continue
            frame = self._parse_line(line.rstrip(b'\r'))
            if frame is not None:
                frames.append(frame)
        del buf[:pos]
        return frames

    def _parse_line(self, line: bytes) -> Frame | None:
        if not line.strip():
            return None
        if _ASCII_LINE.fullmatch(line) is None:
            # Strictly signed decimal integers: int() alone would also take ' 5', '+5', '1_0'.
            self.stats.bad_value += 1
            return None
        values = [int(part) for part in line.split(b',')]
        expected = self._values + (1 if self._timestamp else 0)
        if len(values) != expected:
            self.stats.bad_length += 1
            return None
        device_time = None
        if self._timestamp:
            device_time = values.pop(0)
            if not 0 <= device_time < TIME_MODULO:
                self.stats.bad_value += 1
                return None
        if self._kind == 'imu':
            if not all(-32768 <= v <= 32767 for v in values):
                self.stats.bad_value += 1
                return None
            message: Message = ImuRaw(tuple(values[:3]), values[3], tuple(values[4:]))
        else:
            if not all(LoadCellRaw.MIN_COUNT <= v <= LoadCellRaw.MAX_COUNT for v in values):
                self.stats.bad_value += 1
                return None
            message = LoadCellRaw(tuple(values))
        self.stats.frames += 1
        return Frame(message, None, device_time)


PROTOCOLS = ('binary', 'ascii')


def make_parser(protocol: str, ascii_kind: str = 'load_cell', ascii_channels: int = 2,
                ascii_timestamp: bool = False) -> StreamParser:
    """Return the parser for a port's protocol parameter ('binary' or 'ascii')."""
    if protocol == 'binary':
        return BinaryParser()
    if protocol == 'ascii':
        return AsciiParser(ascii_kind, ascii_channels, ascii_timestamp)
    raise ConfigError(f'protocol must be one of {PROTOCOLS}, got {protocol!r}')
