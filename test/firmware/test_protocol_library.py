"""The firmware's protocol library, built for the host, against docs/PROTOCOL.md byte for byte.

firmware/libraries/SoftgripProtocol/softgrip_protocol.c is the code every sketch links; here
the same source is built as a shared library and called through ctypes. Its frame writer must
give the documented examples exactly, its payload writers the documented payloads, and its
parser must hand back exactly the documented frames from a stream with garbage, a false sync
and damaged frames in it, counting what it dropped as the Python parser does.
"""

from __future__ import annotations

import ctypes
import math
import struct

from devices.test_protocol import documented_examples
import pytest

from softgrip_ros.devices import protocol

from support.firmware import firmware_build


class FrameView(ctypes.Structure):
    _fields_ = [('type', ctypes.c_uint8), ('seq', ctypes.c_uint16), ('time_us', ctypes.c_uint32),
                ('length', ctypes.c_uint8), ('payload', ctypes.POINTER(ctypes.c_uint8))]


class Parser(ctypes.Structure):
    _fields_ = [('buffer', ctypes.c_uint8 * 77), ('length', ctypes.c_uint8),
                ('frames', ctypes.c_uint16), ('garbage_bytes', ctypes.c_uint16),
                ('bad_length', ctypes.c_uint16), ('bad_crc', ctypes.c_uint16),
                ('bad_version', ctypes.c_uint16)]


class MotorCommand(ctypes.Structure):
    _fields_ = [('motor', ctypes.c_uint8), ('armed', ctypes.c_uint8), ('drive', ctypes.c_float),
                ('timeout_ms', ctypes.c_uint16)]


HANDLER = ctypes.CFUNCTYPE(None, ctypes.POINTER(FrameView), ctypes.c_void_p)


@pytest.fixture(scope='module')
def lib():
    library = ctypes.CDLL(str(firmware_build() / 'host' / 'libsoftgrip_protocol.so'))
    u8p = ctypes.POINTER(ctypes.c_uint8)
    library.sg_crc16.restype = ctypes.c_uint16
    library.sg_crc16.argtypes = [ctypes.c_uint16, u8p, ctypes.c_uint8]
    library.sg_frame.restype = ctypes.c_uint8
    library.sg_frame.argtypes = [u8p, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32, u8p,
                                 ctypes.c_uint8]
    library.sg_load_cell_payload.restype = ctypes.c_uint8
    library.sg_load_cell_payload.argtypes = [u8p, ctypes.POINTER(ctypes.c_int32), ctypes.c_uint8]
    library.sg_motor_ack_payload.restype = ctypes.c_uint8
    library.sg_motor_ack_payload.argtypes = [u8p, ctypes.c_uint8, ctypes.c_uint16,
                                             ctypes.c_uint8, ctypes.c_float]
    library.sg_heartbeat_payload.restype = ctypes.c_uint8
    library.sg_heartbeat_payload.argtypes = [u8p, ctypes.c_uint8, ctypes.c_uint16,
                                             ctypes.c_uint32]
    library.sg_error_payload.restype = ctypes.c_uint8
    library.sg_error_payload.argtypes = [u8p, ctypes.c_uint8, ctypes.c_uint16]
    library.sg_decode_motor_command.restype = ctypes.c_uint8
    library.sg_decode_motor_command.argtypes = [u8p, ctypes.c_uint8, ctypes.POINTER(MotorCommand)]
    library.sg_parser_feed.restype = ctypes.c_uint8
    library.sg_parser_feed.argtypes = [ctypes.POINTER(Parser), ctypes.c_uint8, HANDLER,
                                       ctypes.c_void_p]
    return library


def buffer(data: bytes = b'', size: int = 80):
    return (ctypes.c_uint8 * size)(*data)


def c_frame(lib, kind: int, seq: int, time_us: int, payload: bytes) -> bytes:
    out = buffer()
    size = lib.sg_frame(out, kind, seq, time_us, buffer(payload), len(payload))
    return bytes(out[:size])


def test_crc_check_value(lib):
    assert lib.sg_crc16(0xFFFF, buffer(b'123456789'), 9) == 0x29B1


def test_frame_writer_gives_every_worked_example_exactly(lib):
    examples = documented_examples()
    assert len(examples) >= 6
    for example in examples:
        _, _, kind, seq, time_us, length = struct.unpack_from('<HBBHIB', example)
        payload = example[11:11 + length]
        assert c_frame(lib, kind, seq, time_us, payload) == example


def payload_from_c(lib, message: protocol.Message) -> bytes:
    out = buffer()
    if isinstance(message, protocol.LoadCellRaw):
        counts = (ctypes.c_int32 * len(message.counts))(*message.counts)
        size = lib.sg_load_cell_payload(out, counts, len(message.counts))
    elif isinstance(message, protocol.MotorAck):
        size = lib.sg_motor_ack_payload(out, message.motor, message.acked, message.status,
                                        message.applied)
    elif isinstance(message, protocol.Heartbeat):
        size = lib.sg_heartbeat_payload(out, message.state, message.firmware_version,
                                        message.device_dropped)
    elif isinstance(message, protocol.ErrorReport):
        size = lib.sg_error_payload(out, message.code, message.detail)
    else:
        raise AssertionError(f'no firmware writer for {message!r}')
    return bytes(out[:size])


def test_payload_writers_give_the_worked_examples_payloads(lib):
    written = 0
    for example in documented_examples():
        (frame,) = protocol.BinaryParser().feed(example)
        if isinstance(frame.message, (protocol.ImuRaw, protocol.MotorCommand)):
            continue   # the IMU payload is the chip's bytes; a board never writes a command
        assert payload_from_c(lib, frame.message) == example[11:-2]
        written += 1
    assert written == 4


def test_payload_writers_refuse_what_is_not_a_payload(lib):
    out = buffer()
    assert lib.sg_load_cell_payload(out, (ctypes.c_int32 * 1)(8388608), 1) == 0
    assert lib.sg_load_cell_payload(out, (ctypes.c_int32 * 9)(), 9) == 0
    assert lib.sg_motor_ack_payload(out, 0, 1, 4, 0.0) == 0
    assert lib.sg_motor_ack_payload(out, 0, 1, 0, math.nan) == 0
    assert lib.sg_heartbeat_payload(out, 3, 1, 0) == 0


def feed(lib, stream: bytes) -> tuple[list[tuple[int, int, int, bytes]], Parser, int]:
    parser = Parser()
    frames = []

    def on_frame(view, _context):
        v = view.contents
        frames.append((v.type, v.seq, v.time_us, bytes(v.payload[:v.length])))

    handler = HANDLER(on_frame)
    rejected = 0
    for byte in stream:
        rejected |= lib.sg_parser_feed(ctypes.byref(parser), byte, handler, None)
    return frames, parser, rejected


def test_parser_returns_exactly_the_documented_frames_through_garbage(lib):
    examples = documented_examples()
    damaged = bytearray(examples[0])
    damaged[15] ^= 0x10                                  # a payload bit: a bad CRC
    false_sync = b'\xa5\x5a\x01\x01\x00\x00\x00\x00\x00\x00\xff'   # length 255: a bad length
    stream = (b'\x00\x13garbage' + examples[0] + bytes(damaged) + false_sync + examples[1]
              + b'\xa5' + b''.join(examples[2:]))
    frames, parser, rejected = feed(lib, stream)
    expected = []
    for example in examples:
        _, _, kind, seq, time_us, length = struct.unpack_from('<HBBHIB', example)
        expected.append((kind, seq, time_us, example[11:11 + length]))
    assert frames == expected
    python = protocol.BinaryParser()
    assert len(python.feed(stream)) == len(examples)
    assert parser.bad_crc == python.stats.bad_crc == 1
    assert parser.bad_length == python.stats.bad_length == 1
    assert parser.garbage_bytes > 0
    assert rejected & 0x07 == 0x07                       # garbage, bad length, bad CRC
    assert parser.length == 0                            # nothing held after the last frame


def test_parser_drops_another_protocol_version(lib):
    frame = bytearray(documented_examples()[0])
    frame[2] = 2
    crc = lib.sg_crc16(0xFFFF, buffer(bytes(frame[2:-2])), len(frame) - 4)
    frame[-2:] = struct.pack('<H', crc)
    frames, parser, rejected = feed(lib, bytes(frame) + documented_examples()[1])
    assert len(frames) == 1 and parser.bad_version == 1 and rejected & 0x08


def test_motor_command_decoder_takes_only_a_valid_command(lib):
    command_example = next(e for e in documented_examples() if e[3] == 0x10)
    payload = command_example[11:-2]
    command = MotorCommand()
    assert lib.sg_decode_motor_command(buffer(payload), 8, ctypes.byref(command)) == 1
    assert (command.motor, command.armed, command.drive, command.timeout_ms) == (1, 1, 0.25, 50)
    for bad in (payload[:2] + struct.pack('<f', math.nan) + payload[6:],
                payload[:2] + struct.pack('<f', 1.5) + payload[6:],
                payload[:1] + b'\x02' + payload[2:],
                payload[:7]):
        command = MotorCommand()
        assert lib.sg_decode_motor_command(buffer(bad), len(bad), ctypes.byref(command)) == 0
        assert command.motor == 1 and command.drive == 0.0 and command.armed == 0
