"""The load cell's sample pipeline and its tare and span, without ROS."""

from __future__ import annotations

import threading

import pytest

from softgrip_ros.devices.calibration import LoadCellCalibration
from softgrip_ros.devices.hx711 import FilterSettings
from softgrip_ros.devices.load_cell_pipeline import (
    LoadCellCalibrationWorkflow,
    LoadCellPipeline,
    settings_problem,
)
from softgrip_ros.devices.protocol import LoadCellRaw

from support.logs import Log


class Decoder:
    """Stands in for LoadCellDecoder: each 'frame' is already a (stamp_ns, count)."""

    def decode(self, frames, arrival_ns):
        return list(frames)


def make(offset=1000.0, scale=100.0, frozen_samples=4, sign=1.0):
    raws, forces, log = [], [], Log()
    p = LoadCellPipeline(Decoder(), LoadCellCalibration(offset, scale), sign, FilterSettings(),
                         frozen_samples, lambda *a: raws.append(a),
                         lambda stamp, f: forces.append(f), log)
    return p, raws, forces, log


def counts(values, start_ns=1_000_000, period_ns=12_500_000):
    return [(start_ns + i * period_ns, v) for i, v in enumerate(values)]


def test_counts_become_newtons_and_raw_counts_go_out_too():
    p, raws, forces, _ = make()
    p.handle(counts([1100, 1200, 1300]), 0)
    assert forces == pytest.approx([1.0, 2.0, 3.0]) and p.published == 3
    assert [r[1:] for r in raws] == [(1100, 100.0, False), (1200, 200.0, False),
                                     (1300, 300.0, False)]


def test_a_clipping_code_is_no_force_and_is_remembered_for_diagnostics():
    p, raws, forces, _ = make()
    p.handle(counts([1100, LoadCellRaw.MAX_COUNT, 1200]), 0)
    assert forces == pytest.approx([1.0, 2.0]) and p.saturated_samples == 1
    assert raws[1][3] is True and p.saturated_within(p.last_saturated + 1.0)
    assert not p.saturated_within(p.last_saturated + 3.0)


def test_a_frozen_run_publishes_no_force_until_the_counts_move():
    p, _, forces, log = make(frozen_samples=3)
    p.handle(counts([1100, 1150, 1150, 1150, 1150, 1160]), 0)
    assert p.frozen_samples >= 1
    assert len(forces) < 6 and forces[-1] == pytest.approx(1.6)
    assert any(text.startswith('load cell frozen') for _, text in log.lines)


def test_samples_out_of_order_are_dropped():
    p, _, forces, _ = make()
    p.handle(counts([1100, 1200]), 0)
    p.handle(counts([1300], start_ns=0), 0)
    assert len(forces) == 2 and p.order.dropped == 1


def steady(p: LoadCellPipeline, stop: threading.Event, count: int) -> None:
    stamp = 10_000_000
    while not stop.is_set():
        p.handle([(stamp, count + (stamp // 1_000_000) % 3)], 0)
        stamp += 1_000_000
        stop.wait(0.0005)


def run_with_feed(p, count, call):
    stop = threading.Event()
    thread = threading.Thread(target=steady, args=(p, stop, count))
    thread.start()
    try:
        return call()
    finally:
        stop.set()
        thread.join()


def test_a_tare_takes_the_steady_mean_as_offset_and_saves_it(tmp_path):
    p, _, _, log = make()
    published = []
    path = str(tmp_path / 'cell.yaml')
    workflow = LoadCellCalibrationWorkflow(p, path, 'port', published.append, log)
    ok, message = run_with_feed(p, 5000, lambda: workflow.tare(20, 80.0, 200.0, lambda: True))
    assert ok, message
    assert p.calibration.offset == pytest.approx(5001.0, abs=1.0)
    assert workflow.state == 'tared' and message.endswith(f'saved to {path}')
    assert published == [p.calibration]
    assert LoadCellCalibrationWorkflow.from_file(path, LoadCellCalibration(0.0, 1.0))[1] == (
        f'loaded from {path}')


def test_a_span_sets_the_scale_from_the_reference_force():
    p, _, _, log = make(offset=1000.0)
    workflow = LoadCellCalibrationWorkflow(p, '', 'port', lambda c: None, log)
    ok, message = run_with_feed(
        p, 3000, lambda: workflow.span(20, 80.0, 200.0, 10.0, lambda: True))
    assert ok, message
    assert p.calibration.scale == pytest.approx(200.1, abs=0.2)
    assert workflow.state == 'spanned'


def test_a_span_with_no_load_on_the_cell_is_refused():
    p, _, _, log = make(offset=1000.0)
    workflow = LoadCellCalibrationWorkflow(p, '', 'port', lambda c: None, log)
    ok, message = run_with_feed(
        p, 1000, lambda: workflow.span(20, 80.0, 200.0, 10.0, lambda: True))
    assert not ok and message.startswith('span refused')
    assert p.calibration.scale == 100.0


def test_settings_that_do_not_fit_together_are_named():
    good = {'rate': 80.0, 'sign': 1, 'channel': 0, 'channels': 1, 'protocol': 'binary',
            'scale': 1.0}
    assert settings_problem(good) is None
    assert 'rate must be 10 or 80' in settings_problem({**good, 'rate': 40.0})
    assert 'sign' in settings_problem({**good, 'sign': 0})
    assert 'past the 1 counts' in settings_problem({**good, 'channel': 1, 'protocol': 'ascii'})
    assert 'scale' in settings_problem({**good, 'scale': 0.0})
