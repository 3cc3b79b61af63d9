"""bench/: the table's arithmetic, the model bench against the model, the children it starts.

No timing is asserted here: speed is bench/'s business. What is held is that the table says
met, not met and by how much correctly, and that a benchmark still measures the model it
names (the model bench's hand-written baseline must give the model's answer). bench/ is on
the import path through ``pythonpath`` in setup.cfg, as test/ is.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
import re

import common
import pytest
import table
from table import Row

from support import browser

BENCH = Path(__file__).resolve().parents[1] / 'bench'


def test_each_goal_kind_judges_its_own_number():
    assert Row(3, 'm', 'us', 9.5, 46.5, 'numpy', ('<=', 20.0)).met is True
    assert Row(3, 'm', 'us', 25.0, 46.5, 'numpy', ('<=', 20.0)).met is False
    assert Row(4, 'm', 'B/s', 4e6, 3e4, 'load', ('ratio>=', 20.0)).met is True
    assert Row(4, 'm', 'B/s', 4e5, 3e4, 'load', ('ratio>=', 20.0)).met is False
    assert Row(7, 'm', 'ms', 3.9, 2.0, 'bare', ('extra<=', 2.0)).met is True
    assert Row(7, 'm', 'ms', 4.1, 2.0, 'bare', ('extra<=', 2.0)).met is False
    assert Row(12, 'm', 'MB', 100.0, 70.0, 'twin').met is None


def test_a_missed_goal_says_by_how_much_and_nan_is_never_met():
    row = Row(8, 'jitter', 'ms', 1.5, 0.1, 'bare', ('<=', 0.5))
    assert row.shortfall() == '3.00x the goal'
    assert 'NO (3.00x the goal)' in table.text_table([row])
    assert Row(8, 'jitter', 'ms', math.nan, 0.1, 'bare', ('<=', 0.5)).met is False
    assert Row(8, 'jitter', 'ms', 0.2, 0.1, 'bare', ('<=', 0.5)).shortfall() == ''


def test_a_goal_on_the_baseline_needs_one_and_kinds_are_checked():
    with pytest.raises(ValueError, match='needs a baseline'):
        Row(4, 'm', 'B/s', 1.0, None, '', ('ratio>=', 20.0))
    with pytest.raises(ValueError, match='unknown goal kind'):
        Row(4, 'm', 'B/s', 1.0, 1.0, 'x', ('<', 20.0))


def test_rows_survive_results_json_and_print_as_markdown():
    rows = [Row(3, 'update p99', 'us', 9.5, 46.5, 'numpy solve', ('<=', 20.0)),
            Row(12, 'memory | node', 'MB', 104.0, 70.0, 'twin')]
    again = [table.from_dict(json.loads(json.dumps(r.as_dict()))) for r in rows]
    assert again == rows
    markdown = table.markdown_table(again).splitlines()
    assert markdown[0].startswith('| issue | metric | ours |')
    assert markdown[2] == ('| #3 | update p99 | 9.5 us | 46.5 (numpy solve) | 0.204 | <= 20 us '
                           '| yes |')
    assert 'memory / node' in markdown[3]   # a pipe in a cell would break the table


def test_a_figure_that_could_not_be_measured_reads_back_as_not_met():
    import run

    row = Row(12, 'jitter', 'ms', math.nan, math.nan, 'bare', ('<=', 0.5))
    written = json.dumps(run.finite(row.as_dict()), allow_nan=False)   # strict JSON
    again = table.from_dict(json.loads(written))
    assert again.met is False and again.ratio is None
    assert table.cells(again)[2] == 'nan ms'


def test_the_model_benchmark_baseline_agrees_with_the_model_and_gives_its_rows():
    import bench_model

    results = bench_model.run(rounds=1, per_round=20)   # asserts the agreement itself
    rows = bench_model.rows(results)
    assert [r.issue for r in rows] == [3, 3]
    assert all(math.isfinite(r.ours) and r.ours > 0 and r.baseline > 0 for r in rows)


def test_every_child_process_a_benchmark_names_is_in_bench_children():
    named = {name for path in BENCH.glob('bench_*.py')
             for name in re.findall(r"common\.child\('([^']+)'\)", path.read_text())}
    children = {path.name for path in common.CHILDREN.glob('*.py')}
    assert named and named == children   # none missing, none left behind unused
    with pytest.raises(FileNotFoundError, match='no child process'):
        common.child('no_such_child.py')


def test_the_dashboard_benchmark_starts_chromium_as_the_page_test_does():
    assert common.CHROMIUM_FLAGS == browser.FLAGS


def test_the_busy_benchmark_reads_lost_attempts_and_the_grasps_imu_gap_from_a_bag(tmp_path):
    import bench_busy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu
    from std_msgs.msg import String

    from softgrip_ros.trials.bag import BagWriter, Topic, offered_qos
    from softgrip_ros.trials.report import EVENT_TOPIC

    writer = BagWriter(tmp_path / 'bag', segment_seconds=1e6,
                       custom_data={'softgrip.protocol': 'tiny', 'softgrip.rigs': '{}'})
    volatile = (offered_qos(True, False),)
    events = writer.add_topic(Topic(EVENT_TOPIC, 'std_msgs/msg/String', volatile))
    imu = writer.add_topic(Topic('/imu/data', 'sensor_msgs/msg/Imu', volatile))
    for t, fields in ((10.0, {'kind': 'set_grasp'}),
                      (10.5, {'kind': 'attempt_failed', 'reason': 'a controller faulted: '
                              'stale; meanwhile the host took 90 ms (steal): held up'}),
                      (12.0, {'kind': 'release'})):
        data = json.dumps({'configuration': 'a', 'attempt': 1, 'time': t, **fields})
        writer.write(events, round(t * 1e9), serialize_message(String(data=data)))
    # Received every 1 ms from 9 s to 13 s, but for 0.3 s from 11.0 s; the grasp is 10-12 s.
    sample = serialize_message(Imu())
    for k in range(4000):
        t = 9.0 + k * 1e-3
        if not 11.0 < t < 11.3 and not 9.5 < t < 9.9:   # a longer gap before the grasp
            writer.write(imu, round(t * 1e9), sample)
    writer.close()
    assert bench_busy.failed_attempts(tmp_path / 'bag') == [
        'a controller faulted: stale; meanwhile the host took 90 ms (steal): held up']
    assert bench_busy.grasp_gap_ms(tmp_path / 'bag') == pytest.approx(300.0, abs=1.5)


def test_the_suite_profile_reads_threads_from_proc_and_py_spy_stacks(tmp_path):
    import threading

    import profile_suite

    stop = threading.Event()
    worker = threading.Thread(target=lambda: stop.wait(5), name='probe-worker')
    worker.start()
    try:
        times = profile_suite.thread_times(os.getpid())
        assert threading.get_native_id() in {tid for tid, _ in times}
        assert all(spent >= 0.0 for spent in times.values())
    finally:
        stop.set()
        worker.join()
    assert profile_suite.thread_times(2**22 + 12345) == {}   # no such process: nothing
    raw = tmp_path / 'raw.txt'
    raw.write_text('main (a.py:1);loop (a.py:5) 30\nmain (a.py:1);publish (b.py:9) 10\n'
                   'main (a.py:1);loop (a.py:5) 20\n')
    assert profile_suite.own_samples(raw) == [' 83.3%  loop (a.py:5)',
                                              ' 16.7%  publish (b.py:9)']
    assert profile_suite.own_samples(tmp_path / 'none.txt') == []
