"""Random device-time streams with known truth, for the clock mapper's property test.

Each stream is what a board sends: samples taken every period on the device's clock (drifting
against the host's), sent in bursts, arriving late by a floor plus jitter, with events thrown
in: wraps, reboots, replays, single and burst corrupt timestamps (random, or one flipped
decimal digit as on an ASCII line), host stalls and lost frames. Every sample carries the host
time at which it was really taken, so a stamp can be scored against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from softgrip_ros.devices.clock import TIME_MODULO, signed_step

#: Scored from this long after the start and after each reboot: the envelope's warm-up.
SETTLE_S = 2.0


@dataclass
class Sample:
    """One sample as sent: its device time, when it arrived, when it was really taken."""

    device_us: int
    arrival_ns: int
    taken_ns: int
    scored: bool
    genuine: bool = True   # False: a corrupt time, or a replay


@dataclass
class Stream:
    """A stream and how it was made (for a failure's message)."""

    period_s: float
    latency_s: float
    samples: list[Sample] = field(default_factory=list)
    events: list[str] = field(default_factory=list)


def make_stream(rng: np.random.Generator) -> Stream:
    """Return one random stream of 4 to 7 s."""
    period_s = 1.0 / 80.0 if rng.random() < 0.8 else 1.0 / 1000.0
    latency_s = float(rng.choice([0.0, 0.002, 0.004]))
    stream = Stream(period_s, latency_s)
    period_us = period_s * 1e6
    drift = rng.uniform(-200e-6, 200e-6)          # the device's clock against the host's
    jitter_mean_s = rng.uniform(0.0002, min(0.002, period_s / 4))
    host0_ns = int(rng.integers(10**9, 10**15))   # a monotonic clock: any origin
    if rng.random() < 0.3:
        device0_us = TIME_MODULO - int(rng.uniform(0.5e6, 4e6))  # wraps inside the stream
        stream.events.append('wrap')
    else:
        device0_us = int(rng.integers(2_000_000, TIME_MODULO - 10_000_000))
    n = int(rng.uniform(4.0, 7.0) / period_s)
    burst = int(rng.integers(1, 9)) if period_s < 0.005 else int(rng.integers(1, 3))
    reboot_at = int(rng.integers(n // 4, n // 2)) if rng.random() < 0.15 else None
    while reboot_at is not None and abs(signed_step(
            round(device0_us + reboot_at * period_us) % TIME_MODULO, 0)) < 2.5e6:
        # A board that reboots within a couple of seconds of its clock's wrap starts again
        # at times it sent just after the wrap, or would have: no time can tell that reboot
        # from the wrap, and the board's BOOT heartbeat does (the decoders pass it on: test_imu,
        # test_hx711). Here it reboots later.
        reboot_at += int(1.0 / period_s)
    stall = (int(rng.integers(0, n)), int(rng.uniform(0.05, 0.3) / period_s)) \
        if rng.random() < 0.2 else None
    lost = set(rng.integers(0, n, size=int(rng.integers(0, 4)))) if rng.random() < 0.3 \
        else set()
    # An ASCII link has no CRC: a timestamp can come corrupt. A binary one has a CRC, but
    # frames can come twice (its sequence numbers drop those before the mapper; a replay
    # here is one that got through).
    ascii_link = rng.random() < 0.5
    stream.events.append('ascii' if ascii_link else 'binary')
    corrupt: dict[int, str] = {}
    for _ in range(int(rng.integers(0, 4)) if ascii_link else 0):
        at = int(rng.integers(n // 8, n))
        kind = str(rng.choice(['random', 'digit', 'near']))
        for k in range(at, at + int(rng.integers(1, 4))):  # single, or a burst of up to three
            corrupt[k] = kind
    replays = set(rng.integers(n // 8, n, size=int(rng.integers(0, 3)))) \
        if not ascii_link and rng.random() < 0.6 else set()
    for k in corrupt:  # a corrupt time right after lost frames has no neighbour to go by
        lost.difference_update(range(k - 3, k + 1))
    if stall:
        stream.events.append(f'stall at {stall[0]} for {stall[1]} samples')
    stream.events += [f'lost {sorted(lost)}'] * bool(lost)
    stream.events += [f'corrupt {sorted(corrupt.items())}'] * bool(corrupt)
    stream.events += [f'replays after {sorted(replays)}'] * bool(replays)

    boot_k, boot_us, settled_from_ns = 0, device0_us, host0_ns + SETTLE_S * 1e9
    gap_ns = 0
    since_boot = 0   # how many samples were sent before the last reboot
    pending: list[tuple[int, int, int]] = []   # (index, device time, taken) of a burst
    sent: list[Sample] = []

    def flush(extra_late_ns: int) -> None:
        if not pending:
            return
        last_taken = pending[-1][2]
        jitter_ns = int(rng.exponential(jitter_mean_s) * 1e9) + extra_late_ns
        arrival = last_taken + round(latency_s * 1e9) + jitter_ns
        for index, device_us, taken in pending:
            sent.append(Sample(device_us, arrival, taken, taken >= settled_from_ns,
                               index not in corrupt))
        pending.clear()

    for k in range(n):
        if k == reboot_at:
            flush(0)
            gap_ns = int(rng.uniform(0.2, 2.0) * 1e9)
            boot_k, boot_us = k, int(rng.uniform(1_000, 400_000))
            stream.events.append(f'reboot at {k} after {gap_ns / 1e9:.2f} s')
        taken = host0_ns + gap_ns + round(k * period_s * 1e9)
        device_us = round(boot_us + (k - boot_k) * period_us / (1.0 + drift)) % TIME_MODULO
        if k == reboot_at:
            settled_from_ns = taken + SETTLE_S * 1e9
            since_boot = len(sent)
        if k in lost:
            continue
        kind = corrupt.get(k)
        if kind == 'random':
            device_us = int(rng.integers(0, TIME_MODULO))
        elif kind == 'digit':
            digits = list(str(device_us))
            at = int(rng.integers(0, len(digits)))
            digits[at] = str((int(digits[at]) + int(rng.integers(1, 10))) % 10)
            device_us = int(''.join(digits)) % TIME_MODULO
        elif kind == 'near':
            device_us = (device_us + int(rng.choice([-1, 1]) * rng.uniform(2 * period_us,
                                                                            0.99e6))) \
                % TIME_MODULO
        pending.append((k, device_us, taken))
        in_stall = stall is not None and stall[0] <= k < stall[0] + stall[1]
        if len(pending) >= burst and not in_stall:
            flush(0)
        elif in_stall and k == stall[0] + stall[1] - 1:
            flush(0)  # everything held through the stall arrives together, late
        if k in replays and sent:
            flush(0)
            # A frame sent again at once: one of the last few (and none from before a reboot).
            back = int(rng.integers(1, min(8, len(sent) - since_boot) + 1)) \
                if len(sent) > since_boot else 0
            if not back:
                continue
            original = sent[-back]
            sent.append(Sample(original.device_us, sent[-1].arrival_ns + 100_000,
                               original.taken_ns, original.scored, False))
    flush(0)
    stream.samples = sent
    return stream
