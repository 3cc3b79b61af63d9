"""HX711 readings without ROS: conversion, saturation, filters, tare and span, the decoder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softgrip_ros.devices import protocol
from softgrip_ros.devices.hx711 import (
    FilterSettings,
    ForceConverter,
    LoadCellDecoder,
    SteadyCollector,
    saturated,
    span_scale,
)
from softgrip_ros.errors import ConfigError


def test_the_clipping_codes_are_saturated_and_nothing_else():
    assert saturated(0x7FFFFF) and saturated(-0x800000)
    assert not saturated(0x7FFFFE) and not saturated(-0x7FFFFF) and not saturated(0)


def test_counts_become_newtons_through_offset_scale_and_sign():
    assert ForceConverter(-35000, 20000)(-35000 + 20000 * 3) == pytest.approx(3.0)
    assert ForceConverter(-35000, 20000, sign=-1.0)(-35000 + 20000 * 3) == pytest.approx(-3.0)


def test_a_median_removes_a_single_spike():
    convert = ForceConverter(0, 1000, filters=FilterSettings(median_window=3))
    out = [convert(c) for c in (1000, 1000, 90000, 1000, 1000)]
    assert out == pytest.approx([1.0] * 5)


def test_the_low_pass_starts_settled_and_follows_a_first_order_step():
    settings = FilterSettings(lowpass_cutoff=5.0, rate=80.0)
    convert = ForceConverter(0, 1000, filters=settings)
    assert convert(0) == pytest.approx(0.0)
    out = np.array([convert(1000) for _ in range(80)])
    # One time constant (1 / (2 pi 5 Hz) = 32 ms, between 2 and 3 samples) to ~63 %.
    assert 0.55 < out[2] < 0.75 and out[-1] == pytest.approx(1.0, abs=1e-6)
    assert settings.delay == pytest.approx(1.0 / (2.0 * math.pi * 5.0))


@pytest.mark.parametrize('kwargs', [{'median_window': 4}, {'median_window': 17},
                                    {'lowpass_cutoff': 40.0}, {'lowpass_cutoff': math.nan},
                                    {'rate': 20.0}])
def test_filters_the_cell_cannot_run_are_refused(kwargs):
    with pytest.raises(ConfigError):
        FilterSettings(**kwargs)


def test_a_steady_window_gives_its_mean_and_an_unsteady_or_saturated_one_is_refused():
    rng = np.random.default_rng(0)
    steady = SteadyCollector(80, max_stddev=200.0)
    for c in rng.normal(5000.0, 40.0, 80):
        steady.add(int(c))
    mean, why = steady.mean()
    assert mean == pytest.approx(5000.0, abs=20.0) and why == ''
    moving = SteadyCollector(80, max_stddev=200.0)
    for k in range(80):
        moving.add(5000 + 100 * k)  # a load being applied
    assert moving.mean()[0] is None and 'unsteady' in moving.mean()[1]
    clipped = SteadyCollector(10)
    for _ in range(10):
        clipped.add(0x7FFFFF)
    assert clipped.mean()[0] is None and 'saturated' in clipped.mean()[1]


def test_a_span_is_counts_per_newton_and_refuses_a_reference_that_was_not_applied():
    assert span_scale(-35000 + 200000, -35000, 10.0, noise=40.0) == pytest.approx(20000.0)
    with pytest.raises(ConfigError, match='moved only'):
        span_scale(-34950, -35000, 10.0, noise=40.0)
    with pytest.raises(ConfigError, match='reference_force'):
        span_scale(0, 0, 0.0, noise=40.0)


def test_the_decoder_takes_its_channel_stamped_by_device_time():
    decoder = LoadCellDecoder(channel=1)
    frames = [protocol.Frame(protocol.LoadCellRaw((10, 20 + k)), k, 1_000 + 12_500 * k)
              for k in range(3)]
    frames.append(protocol.Frame(protocol.LoadCellRaw((5,)), 3, 50_000))  # no channel 1
    out = decoder.decode(frames, arrival_ns=1_000_000_000)
    assert [count for _, count in out] == [20, 21, 22]
    assert [b[0] - a[0] for a, b in zip(out, out[1:])] == [12_500_000] * 2
    assert decoder.stats.missing_channel == 1


def test_the_decoder_restarts_its_clock_on_a_boot_heartbeat_and_on_a_reconnection():
    decoder = LoadCellDecoder()
    frames = [protocol.Frame(protocol.LoadCellRaw((10,)), k, 2_000_000 + 12_500 * k)
              for k in range(40)]
    decoder.decode(frames, arrival_ns=10**12)
    assert decoder.clock.resets == 0
    running = protocol.Frame(protocol.Heartbeat(protocol.Heartbeat.STATE_RUNNING, 1, 0), 40, 0)
    booted = protocol.Frame(protocol.Heartbeat(protocol.Heartbeat.STATE_BOOT, 1, 0), 0, 500)
    decoder.decode([running], arrival_ns=10**12 + 10**6)
    assert decoder.clock.resets == 0
    decoder.decode([booted, booted], arrival_ns=10**12 + 2 * 10**6)
    assert decoder.clock.resets == 1          # once for the boot, not per heartbeat
    decoder.reset()                            # what the reader does when the link drops
    assert decoder.clock.resets == 2 and decoder.clock.last_raw is None
