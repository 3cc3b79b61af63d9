"""Benchmark of the wire-protocol parsers, as a ratio to the rig's real load.

The load: a 1 kHz MPU6050 stream (IMU_RAW frames, 27 bytes) plus two load cells at 80 Hz (a
LOAD_CELL frame each, 18 bytes): 29,880 bytes and 1,160 frames per second. Ten seconds of it are
cut into chunks the way a serial read returns them (random sizes up to 512 bytes) and fed to
one parser in one thread; the sustained rate is that parser's bytes per second of processor
time. Each repetition gives a ratio to the load; their percentiles are printed (p1 is the
slowest repetition, the figure that has to stay above 20x). The ASCII parser is timed on the
same samples written as lines.
"""

from __future__ import annotations

import random
import sys
import time

import common
import numpy as np
from table import Row

from softgrip_ros.devices import protocol

SECONDS = 10
IMU_HZ = 1000
CELL_HZ = 80
TARGET_RATIO = 20.0


def binary_stream(seconds: int) -> tuple[bytes, int]:
    """Return the rig's binary traffic for ``seconds`` seconds, and its frame count."""
    rng = random.Random(1)
    events = [(k * 1_000_000 // IMU_HZ, 'imu') for k in range(IMU_HZ * seconds)]
    for cell in range(2):
        events += [(k * 1_000_000 // CELL_HZ + 300 * cell, 'cell')
                   for k in range(CELL_HZ * seconds)]
    events.sort()
    frames = []
    for seq, (time_us, kind) in enumerate(events):
        if kind == 'imu':
            message = protocol.ImuRaw(tuple(rng.randint(-32768, 32767) for _ in range(3)),
                                      rng.randint(-32768, 32767),
                                      tuple(rng.randint(-32768, 32767) for _ in range(3)))
        else:
            message = protocol.LoadCellRaw((rng.randint(-8388608, 8388607),))
        frames.append(protocol.encode(message, seq, time_us))
    return b''.join(frames), len(frames)


def ascii_stream(seconds: int) -> bytes:
    """Return the same sample counts as ASCII load-cell lines with timestamps."""
    rng = random.Random(2)
    lines = [b'%d,%d,%d\n' % (k * 1000, rng.randint(-8388608, 8388607),
                              rng.randint(-8388608, 8388607))
             for k in range((IMU_HZ + 2 * CELL_HZ) * seconds)]
    return b''.join(lines)


def chunks(stream: bytes, seed: int) -> list[bytes]:
    """Cut a stream into serial-read-sized pieces."""
    rng = random.Random(seed)
    out, pos = [], 0
    while pos < len(stream):
        size = rng.randint(1, 512)
        out.append(stream[pos:pos + size])
        pos += size
    return out


def rate(make_parser, pieces: list[bytes], expected_frames: int) -> float:
    """Return bytes per second of processor time for one pass over the pieces."""
    parser = make_parser()
    count = 0
    start = time.process_time()
    for piece in pieces:
        count += len(parser.feed(piece))
    elapsed = time.process_time() - start
    if count != expected_frames:
        raise RuntimeError(f'parser returned {count} frames, expected {expected_frames}')
    return sum(map(len, pieces)) / elapsed


def run(repetitions: int) -> dict[str, dict]:
    """Time both parsers and return ratio percentiles against the load."""
    stream, frame_count = binary_stream(SECONDS)
    text = ascii_stream(SECONDS)
    results = {}
    for name, data, make, frames in (
            ('binary', stream, protocol.BinaryParser, frame_count),
            ('ascii', text, lambda: protocol.AsciiParser('load_cell', 2, True), frame_count)):
        # Each format against its own load: the same samples per second, in its own bytes.
        load = len(data) / SECONDS
        ratios = [rate(make, chunks(data, rep), frames) / load for rep in range(repetitions)]
        p1, p50, p99 = np.percentile(ratios, [1, 50, 99])
        results[name] = {'ratio_p1': float(p1), 'ratio_p50': float(p50), 'ratio_p99': float(p99),
                         'load_bytes_per_s': load,
                         'meets_target': bool(p1 >= TARGET_RATIO)}
    return results


def rows(r: dict) -> list[Row]:
    """Return the summary table's rows: each parser's slowest round against the rig's load."""
    return [Row(4, f'{name} parser throughput, p1 of 15 rounds', 'B/s',
                r[name]['ratio_p1'] * r[name]['load_bytes_per_s'], r[name]['load_bytes_per_s'],
                "the rig's load", ('ratio>=', TARGET_RATIO)) for name in ('binary', 'ascii')]


def main(argv: list[str] | None = None) -> int:
    """Run the parser benchmark and print its table; write JSON when asked."""
    parser = common.parser(__doc__.splitlines()[0])
    parser.add_argument('--repetitions', type=int, default=15)
    args = parser.parse_args(argv)
    results = run(args.repetitions)
    print("protocol: parser throughput as a multiple of the rig's load "
          '(1 kHz IMU + two 80 Hz load cells), one core')
    print(f'{"parser":<7} {"load B/s":>9} {"p1":>7} {"p50":>7} {"p99":>7} {"target":>7} '
          f'{"met":>4}')
    for name, r in results.items():
        print(f'{name:<7} {r["load_bytes_per_s"]:9.0f} {r["ratio_p1"]:6.1f}x '
              f'{r["ratio_p50"]:6.1f}x {r["ratio_p99"]:6.1f}x {TARGET_RATIO:6.0f}x '
              f'{common.verdict(r["meets_target"]):>4}')
    common.write_json(args.json, results)
    return 0


if __name__ == '__main__':
    sys.exit(main())
