"""The wire protocol: the documented bytes, round trips, splits, and fuzzing of both parsers."""

from __future__ import annotations

import math
from pathlib import Path
import re

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from softgrip_ros.devices import protocol as p
from softgrip_ros.errors import ConfigError

DOC = Path(__file__).resolve().parents[2] / 'docs/PROTOCOL.md'


def documented_examples() -> list[bytes]:
    blocks = re.findall(r'```\n([0-9a-f ]+)\n```', DOC.read_text())
    return [bytes.fromhex(block) for block in blocks]


def test_crc_is_ccitt_false():
    assert p.crc16(b'123456789') == 0x29B1


def test_the_worked_examples_in_protocol_md_are_exact():
    imu, cell, command, ack, heartbeat, error = documented_examples()
    assert ack == p.encode(p.MotorAck(1, 300, 0, 0.25), 17, 2_500_000)
    assert heartbeat == p.encode(p.Heartbeat(1, 1, 3), 18, 2_600_000)
    assert error == p.encode(p.ErrorReport(3, 7), 19, 2_700_000)
    assert [p.crc16(f[2:-2]) for f in (ack, heartbeat, error)] == [0xC405, 0xE6A4, 0x259B]
    # Every message type has its worked example.
    kinds = {frame[3] for frame in documented_examples()}
    assert kinds == set(p.MESSAGE_TYPES)
    assert imu == p.encode(p.ImuRaw((1, -2, 16384), -500, (3, 4, -5)), 7, 123456)
    assert cell == p.encode(p.LoadCellRaw((-1000, 250000)), 8, 4294967000)
    assert command == p.encode(p.MotorCommand(1, True, 0.25, 50), 300, 0)
    assert p.crc16(imu[2:-2]) == 0x7B06 and imu[-2:] == b'\x06\x7b'
    assert p.crc16(cell[2:-2]) == 0x455E
    assert p.crc16(command[2:-2]) == 0x18A0
    frames = p.BinaryParser().feed(imu + cell + command)
    assert [f.seq for f in frames] == [7, 8, 300]
    assert frames[1].device_time_us == 4294967000


int16 = st.integers(-32768, 32767)
count24 = st.integers(p.LoadCellRaw.MIN_COUNT, p.LoadCellRaw.MAX_COUNT)
float32 = st.floats(-1.0, 1.0, width=32)
messages = st.one_of(
    st.builds(p.ImuRaw, st.tuples(int16, int16, int16), int16, st.tuples(int16, int16, int16)),
    st.builds(p.LoadCellRaw, st.lists(count24, min_size=1, max_size=8).map(tuple)),
    st.builds(p.MotorCommand, st.integers(0, 255), st.booleans(), float32,
              st.integers(0, 65535)),
    st.builds(p.MotorAck, st.integers(0, 255), st.integers(0, 65535), st.integers(0, 3),
              st.floats(-1e6, 1e6, width=32)),
    st.builds(p.Heartbeat, st.integers(0, 2), st.integers(0, 65535),
              st.integers(0, 2 ** 32 - 1)),
    st.builds(p.ErrorReport, st.integers(0, 255), st.integers(0, 65535)),
)
streams = st.lists(messages, min_size=1, max_size=30)


def encode_all(msgs, first_seq=0, time_us=0):
    return b''.join(p.encode(m, first_seq + i, time_us + 1000 * i) for i, m in enumerate(msgs))


@given(messages, st.integers(0, 65535), st.integers(0, 2 ** 32 - 1))
def test_round_trip(message, seq, time_us):
    frames = p.BinaryParser().feed(p.encode(message, seq, time_us))
    assert frames == [p.Frame(message, seq, time_us)]


@settings(max_examples=150)
@given(streams, st.data())
def test_any_split_of_a_stream_gives_the_same_frames(msgs, data):
    stream = encode_all(msgs, first_seq=65530)  # crosses the sequence wrap
    whole = p.BinaryParser().feed(stream)
    assert [f.message for f in whole] == msgs
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=20)))
    parser = p.BinaryParser()
    pieces = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        pieces += parser.feed(stream[a:b])
    assert pieces == whole
    assert parser.stats.dropped == 0 and parser.stats.sequence_gaps == 0


def assert_only_genuine_frames(frames, stream):
    """Every frame a parser yields re-encodes to bytes that are in its input, CRC and all."""
    for frame in frames:
        encoded = p.encode(frame.message, frame.seq, frame.device_time_us)
        assert encoded in stream
        assert p.crc16(encoded[2:-2]) == int.from_bytes(encoded[-2:], 'little')


@settings(max_examples=200)
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise_and_never_make_a_frame_up(garbage):
    parser = p.BinaryParser()
    frames = parser.feed(garbage)
    assert_only_genuine_frames(frames, garbage)
    assert len(parser._buffer) <= p.MAX_FRAME


@settings(max_examples=150)
@given(streams, st.data())
def test_bit_flips_and_truncation_lose_frames_but_never_corrupt_one(msgs, data):
    stream = bytearray(encode_all(msgs))
    for _ in range(data.draw(st.integers(1, 8))):
        bit = data.draw(st.integers(0, 8 * len(stream) - 1))
        stream[bit // 8] ^= 1 << (bit % 8)
    cut = data.draw(st.integers(0, len(stream)))
    stream = bytes(stream[:cut])
    parser = p.BinaryParser()
    frames = parser.feed(stream)
    assert_only_genuine_frames(frames, stream)
    for frame in frames:
        assert frame.message in msgs


@settings(max_examples=30)
@given(st.binary(min_size=1, max_size=64), streams)
def test_oversized_garbage_is_skipped_and_the_parser_resynchronises(chunk, msgs):
    garbage = chunk * (200_000 // len(chunk))
    stream = encode_all(msgs)
    parser = p.BinaryParser()
    frames = parser.feed(garbage)
    assert len(parser._buffer) <= p.MAX_FRAME
    frames += parser.feed(stream)
    assert_only_genuine_frames(frames, garbage + stream)
    # Whatever the garbage was, once it ends the real frames come through (a partial false
    # frame at the seam can swallow at most the frames that overlap its claimed length).
    tail = [f.message for f in frames[-len(msgs):]]
    assert tail[-1] == msgs[-1]


def frame_with(kind=1, version=1, payload=b'\x00' * 14, seq=1, length=None, crc=None):
    body = p.HEADER.pack(version, kind, seq, 0, len(payload) if length is None else length)
    body += payload
    return p.SYNC + body + p.CRC.pack(p.crc16(body) if crc is None else crc)


@pytest.mark.parametrize('frame, counter', [
    (frame_with(crc=0x1234), 'bad_crc'),
    (frame_with(version=2), 'bad_version'),
    (frame_with(kind=0x55), 'unknown_type'),
    (frame_with(payload=b'\x00' * 13), 'bad_value'),
    (frame_with(kind=2, payload=b'\x09' + b'\x00' * 36), 'bad_value'),
    (frame_with(kind=2, payload=b'\x01\x00\x00\x80\x00'), 'bad_value'),  # beyond 24 bits
    (frame_with(kind=0x10, payload=b'\x01\x01' + b'\x00\x00\xc0\x7f' + b'\x32\x00'),
     'bad_value'),  # drive NaN
    (frame_with(length=200, payload=b''), 'bad_length'),
])
def test_each_kind_of_bad_frame_is_dropped_and_counted(frame, counter):
    good = p.encode(p.Heartbeat(1, 3, 0), 2, 0)
    parser = p.BinaryParser()
    frames = parser.feed(frame + good)
    assert [f.message for f in frames] == [p.Heartbeat(1, 3, 0)]
    assert getattr(parser.stats, counter) == 1
    assert parser.stats.dropped == 1


def test_sequence_gaps_are_counted_duplicates_dropped():
    hb = p.Heartbeat(1, 1, 0)
    parser = p.BinaryParser()
    stream = b''.join(p.encode(hb, s, 0) for s in (10, 11, 11, 15, 3, 16))
    assert [f.seq for f in parser.feed(stream)] == [10, 11, 15, 16]
    assert parser.stats.duplicates == 2  # 11 again, and 3 from behind
    assert (parser.stats.sequence_gaps, parser.stats.lost_frames) == (1, 3)
    parser.reset()  # a reconnection starts the sequence afresh
    assert [f.seq for f in parser.feed(p.encode(hb, 5, 0))] == [5]


def test_garbage_before_a_frame_is_counted():
    parser = p.BinaryParser()
    frames = parser.feed(b'\x00\xa5\x13\x37' + p.encode(p.Heartbeat(1, 1, 0), 0, 0))
    assert len(frames) == 1 and parser.stats.garbage_bytes == 4


def test_motor_commands_refuse_non_finite_or_out_of_range_drive():
    for drive in (math.nan, math.inf, 1.5, -1.01):
        with pytest.raises(ConfigError, match='drive'):
            p.encode(p.MotorCommand(0, True, drive, 50), 0, 0)


# ASCII lines ---------------------------------------------------------------------------------

def test_ascii_load_cell_lines_with_timestamps():
    parser = p.make_parser('ascii', 'load_cell', 2, True)
    frames = parser.feed(b'123456,-1000,250000\r\n\n99,1,2\n')
    assert frames == [p.Frame(p.LoadCellRaw((-1000, 250000)), None, 123456),
                      p.Frame(p.LoadCellRaw((1, 2)), None, 99)]


def test_ascii_imu_lines():
    parser = p.AsciiParser('imu')
    (frame,) = parser.feed(b'1,-2,16384,-500,3,4,-5\n')
    assert frame.message == p.ImuRaw((1, -2, 16384), -500, (3, 4, -5))
    assert frame.device_time_us is None


@pytest.mark.parametrize('line, counter', [
    (b'1,2,3\n', 'bad_length'),
    (b'1\n', 'bad_length'),
    (b'1,x\n', 'bad_value'),
    (b'1,2.5\n', 'bad_value'),
    (b'1,\xff\n', 'bad_value'),
    (b'1,9000000\n', 'bad_value'),
    (b'9' * 300 + b'\n', 'oversize'),
])
def test_bad_ascii_lines_are_dropped_and_counted(line, counter):
    parser = p.AsciiParser('load_cell', channels=2)
    frames = parser.feed(line + b'5,6\n')
    assert [f.message for f in frames] == [p.LoadCellRaw((5, 6))]
    assert getattr(parser.stats, counter) == 1


@settings(max_examples=100)
@given(st.lists(st.tuples(st.integers(0, 2 ** 32 - 1), count24, count24), min_size=1,
                max_size=40), st.data())
def test_ascii_any_split_gives_the_same_frames(rows, data):
    stream = b''.join(b'%d,%d,%d\n' % row for row in rows)
    whole = p.AsciiParser('load_cell', 2, True).feed(stream)
    assert [(f.device_time_us, *f.message.counts) for f in whole] == rows
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=15)))
    parser = p.AsciiParser('load_cell', 2, True)
    pieces = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        pieces += parser.feed(stream[a:b])
    assert pieces == whole


@settings(max_examples=200)
@given(st.binary(max_size=3000))
def test_ascii_random_bytes_never_raise(garbage):
    parser = p.AsciiParser('load_cell', 2, True)
    for frame in parser.feed(garbage):
        assert b'%d,%d,%d' % (frame.device_time_us, *frame.message.counts) in garbage
    assert len(parser._buffer) <= 129


def test_unknown_protocols_and_kinds_are_refused():
    with pytest.raises(ConfigError, match='protocol must be one of'):
        p.make_parser('morse')
    with pytest.raises(ConfigError, match='ascii kind'):
        p.make_parser('ascii', 'thermometer')
    with pytest.raises(ConfigError, match='channels'):
        p.make_parser('ascii', 'load_cell', 0)


@pytest.mark.parametrize('line', [b' 5,6\n', b'+5,6\n', b'1_0,6\n', b'5, 6\n', b'5,6,\n'])
def test_ascii_fields_are_strictly_decimal(line):
    parser = p.AsciiParser('load_cell', channels=2)
    assert parser.feed(line) == []
    assert parser.stats.bad_value == 1


def test_a_sender_that_restarts_its_count_is_followed_not_silenced():
    hb = p.Heartbeat(1, 1, 0)
    parser = p.BinaryParser()
    stream = b''.join(p.encode(hb, s, 0) for s in (1000, 1001, 991, 0, 1, 2))
    assert [f.seq for f in parser.feed(stream)] == [1000, 1001, 0, 1, 2]
    assert parser.stats.duplicates == 1 and parser.stats.restarts == 1


@pytest.mark.parametrize('message', [
    p.LoadCellRaw(tuple(range(9))), p.LoadCellRaw((1 << 23,)), p.Heartbeat(7, 0, 0),
    p.MotorAck(0, 0, 9, 0.0), p.MotorAck(0, 0, 0, math.nan), p.MotorCommand(256, True, 0.1, 5),
    p.MotorCommand(0, True, 0.1, 70000),
])
def test_encode_refuses_what_the_parser_would_drop(message):
    with pytest.raises(ConfigError):
        p.encode(message, 0, 0)


@settings(max_examples=150)
@given(st.lists(st.tuples(st.integers(0, 2 ** 32 - 1), count24, count24), min_size=1,
                max_size=30), st.data())
def test_ascii_bit_flips_and_truncation_never_make_a_value_up(rows, data):
    stream = bytearray(b''.join(b'%d,%d,%d\n' % row for row in rows))
    for _ in range(data.draw(st.integers(1, 6))):
        bit = data.draw(st.integers(0, 8 * len(stream) - 1))
        stream[bit // 8] ^= 1 << (bit % 8)
    stream = bytes(stream[:data.draw(st.integers(0, len(stream)))])
    whole_lines = {tuple(int(v) for v in raw.split(b','))
                   for raw in stream.replace(b'\r', b'').split(b'\n')
                   if re.fullmatch(rb'-?[0-9]+(,-?[0-9]+)*', raw)}
    for frame in p.AsciiParser('load_cell', 2, True).feed(stream):
        # Every value came from one whole, well-formed line of the input.
        assert (frame.device_time_us, *frame.message.counts) in whole_lines


def test_a_board_that_reboots_before_its_count_passes_the_replay_window_is_followed():
    # The case: 240 frames at 80 Hz (3 s), a reboot, and the new count starts at 0 with
    # the board's clock back in its first second. Those are not replays: every one is kept.
    raw = p.LoadCellRaw((5,))
    before = b''.join(p.encode(raw, s, 12_500 * s) for s in range(240))
    after = b''.join(p.encode(raw, s, 2_000 + 12_500 * s) for s in range(300))
    parser = p.BinaryParser()
    assert len(parser.feed(before)) == 240
    assert len(parser.feed(after)) == 300
    assert parser.stats.duplicates == 0 and parser.stats.restarts == 1


def test_a_boot_heartbeat_tells_a_reboot_inside_the_boards_first_second():
    # Rebooted 0.5 s after boot: its clock was never past the first second, so only its BOOT
    # heartbeat says so. A replay (the same numbers, no BOOT) is still dropped.
    raw = p.LoadCellRaw((5,))
    parser = p.BinaryParser()
    assert len(parser.feed(b''.join(p.encode(raw, s, 12_500 * s) for s in range(40)))) == 40
    assert parser.feed(p.encode(raw, 30, 375_000)) == []           # a replay
    boot = p.encode(p.Heartbeat(p.Heartbeat.STATE_BOOT, 1, 0), 0, 1_000)
    again = b''.join(p.encode(raw, s, 1_000 + 12_500 * s) for s in range(1, 41))
    frames = parser.feed(boot + again)
    assert len(frames) == 41 and parser.stats.restarts == 1 and parser.stats.duplicates == 1


def test_the_boot_watch_says_a_reboot_once_per_boot():
    watch = p.BootWatch()
    boot, running = p.Heartbeat(0, 1, 0), p.Heartbeat(1, 1, 0)
    said = [watch.rebooted(m) for m in (boot, boot, running, running, boot, p.LoadCellRaw((1,)))]
    assert said == [True, False, False, False, True, False]


def test_heartbeats_give_the_firmware_version_and_an_old_one_is_told_once_per_change():
    told: list[str] = []
    stats = p.DecoderStats(warn=told.append)
    stats.note(p.Heartbeat(p.Heartbeat.STATE_RUNNING, p.OLDEST_FIRMWARE, 0))
    assert stats.firmware_version == p.OLDEST_FIRMWARE and told == []
    old = p.OLDEST_FIRMWARE - 1
    for _ in range(3):
        stats.note(p.Heartbeat(p.Heartbeat.STATE_RUNNING, old, 0))
    assert stats.firmware_version == old
    assert len(told) == 1 and '\n' not in told[0]
    assert f'version {old}' in told[0] and f'({p.OLDEST_FIRMWARE})' in told[0]
    assert p.firmware_warning(p.OLDEST_FIRMWARE + 1) is None


def test_a_device_error_is_named_in_diagnostics():
    stats = p.DecoderStats()
    stats.note(p.ErrorReport(5, 8))
    stats.note(p.ErrorReport(4, 3))
    assert stats.device_errors == 2
    assert stats.last_device_error == 'device error code 4 (frames rejected), detail 3'
    stats.note(p.ErrorReport(99, 1))
    assert 'unknown code' in stats.last_device_error
