"""The clock mapper over random streams: no settled stamp off by a period, none after arrival.

``SOFTGRIP_CLOCK_STREAMS`` sets how many streams (``make fuzz`` runs 100,000; the default
keeps ``make test`` quick). Each stream is seeded by its index, so a failure names the seed
that reproduces it: ``make_stream(np.random.default_rng(seed))``.
"""

from __future__ import annotations

from itertools import groupby
import os

import numpy as np

from softgrip_ros.devices.clock import DeviceClockMapper, stamp_burst

from support.clock_streams import make_stream

STREAMS = int(os.environ.get('SOFTGRIP_CLOCK_STREAMS', '300'))
#: Periods a published corrupt time may be off: one that lands where a genuine sample could
#: be (within a period or so of the truth, after the last believed one) looks like one, and no
#: mapper can tell; in a run of corrupt times, two such can stand a period or two apart.
CORRUPT_ALLOWANCE = 3.0


def score(seed: int) -> tuple[list[str], list[str]]:
    """Run one stream through stamp_burst as a decoder does; return what went wrong, and why.

    As the drivers do, a sample stamped at or before the last one published is dropped. Every
    genuine sample once settled must be published, within a period of when it was taken,
    unless a corrupt sample just before it came with its very time (two samples claiming one
    instant: the drivers keep the first). A corrupt or replayed one may be dropped, and if it
    is published, it must be within CORRUPT_ALLOWANCE periods. No stamp may be after its
    sample's arrival.
    """
    stream = make_stream(np.random.default_rng(seed))
    mapper = DeviceClockMapper(stream.latency_s, period_s=stream.period_s)
    period_ns = round(stream.period_s * 1e9)
    wrong: list[str] = []
    published = None
    index = 0
    claimed: list[int] = []   # the times corrupt samples brought lately
    for arrival, group in groupby(stream.samples, key=lambda s: s.arrival_ns):
        burst = list(group)
        stamps = stamp_burst(mapper, arrival, [s.device_us for s in burst], period_ns)
        for sample, stamp in zip(burst, stamps):
            if stamp > arrival:
                wrong.append(f'#{index} stamped {(stamp - arrival) / 1e6:.3f} ms after arrival')
            shown = published is None or stamp > published
            published = stamp if shown else published
            error = (stamp - sample.taken_ns) / period_ns
            if not sample.genuine:
                claimed = (claimed + [sample.device_us])[-16:]
            if sample.scored and sample.genuine and not shown \
                    and sample.device_us not in claimed:
                wrong.append(f'#{index} dropped (off by {error:.2f} periods)')
            elif sample.scored and shown and abs(error) > (1.0 if sample.genuine else
                                                          CORRUPT_ALLOWANCE):
                wrong.append(f'#{index} off by {error:.2f} periods'
                             + ('' if sample.genuine else ' (corrupt or a replay)'))
            index += 1
    return wrong, stream.events


def test_no_settled_stamp_is_off_by_a_period_and_none_is_after_its_arrival():
    failures = []
    for seed in range(STREAMS):
        wrong, events = score(seed)
        if wrong:
            failures.append((seed, len(wrong), wrong[:3], events))
    assert not failures, (len(failures), failures[:5])
