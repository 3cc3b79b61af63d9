"""SCHED_FIFO for a control thread: taken where permitted, refused in one line elsewhere."""

from __future__ import annotations

import os
import threading

import pytest

from softgrip_ros.control import realtime
from softgrip_ros.control.realtime import PRIORITY_RANGE, use_fifo_priority


def in_thread(priority: int) -> tuple[str, int]:
    """Ask for ``priority`` in a new thread; return the answer and the thread's policy."""
    out: list = []

    def ask() -> None:
        out.append(use_fifo_priority(priority))
        out.append(os.sched_getscheduler(0))
    thread = threading.Thread(target=ask)
    thread.start()
    thread.join()
    return out[0], out[1]


def test_zero_asks_for_nothing_and_keeps_normal_scheduling():
    assert in_thread(0) == ('', os.SCHED_OTHER)


@pytest.mark.parametrize('priority', [-1, PRIORITY_RANGE[1] + 1, 200])
def test_a_priority_outside_the_range_is_refused_with_the_range(priority):
    answer, policy = in_thread(priority)
    assert answer == f'priority {priority} is outside 1..98'
    assert policy == os.SCHED_OTHER


def test_the_thread_runs_fifo_where_permitted_else_says_why():
    answer, policy = in_thread(10)
    if answer:   # not root, no CAP_SYS_NICE, no rtprio limit: the one-line reason, no raise
        assert 'not permitted' in answer and policy == os.SCHED_OTHER
    else:
        assert policy == os.SCHED_FIFO
    # Only the asking thread changed: this one (and so the process's others) did not.
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


PROCESS_CHILD = """
import os, sys, threading
from softgrip_ros.control.realtime import use_fifo_priority, use_fifo_priority_for_process
priority = int(sys.argv[1])
gate, ready = threading.Event(), threading.Event()
before = threading.Thread(target=gate.wait)
before.start()
def above():
    # A thread already above the process's priority (a force loop) must keep its own.
    use_fifo_priority(priority + 5 if priority else 0)
    ready.set()
    gate.wait()
higher = threading.Thread(target=above)
higher.start()
ready.wait()
try:
    answer = use_fifo_priority_for_process(priority)
    after = []
    later = threading.Thread(target=lambda: after.append(os.sched_getscheduler(0)))
    later.start()
    later.join()
    policies = set()
    for t in os.listdir('/proc/self/task'):
        try:
            policies.add(os.sched_getscheduler(int(t)))
        except ProcessLookupError:
            pass  # `later`, joined but still listed a moment
    kept = os.sched_getparam(higher.native_id).sched_priority
finally:
    gate.set()  # else an error above leaves the process waiting for its threads for ever
before.join()
higher.join()
print(repr(answer), sorted(policies), after[0], kept)
"""


@pytest.mark.system   # a child process
@pytest.mark.parametrize('priority', [0, 12])
def test_the_whole_process_runs_fifo_threads_started_before_and_after(priority):
    import ast
    import subprocess
    import sys

    out = subprocess.run([sys.executable, '-c', PROCESS_CHILD, str(priority)],
                         capture_output=True, text=True, timeout=60, check=True).stdout.split()
    answer = ast.literal_eval(out[0])
    wanted = os.SCHED_OTHER if priority == 0 or answer else os.SCHED_FIFO
    if answer:
        assert 'not permitted' in answer
    assert out[1:3] == [f'[{wanted}]', str(wanted)], out
    # Never lowered: the thread at priority + 5 stays there (0 where nothing was granted).
    assert out[3] == ('0' if priority == 0 or answer else str(priority + 5)), out


@pytest.mark.system   # a child process
def test_freezing_leaves_what_was_built_out_of_later_collections():
    import subprocess
    import sys

    child = ('import gc\n'
             'from softgrip_ros.control.realtime import freeze_startup_objects\n'
             'built = [[i] for i in range(20000)]\n'
             'freeze_startup_objects()\n'
             'frozen = gc.get_freeze_count()\n'
             'later = [[i] for i in range(100)]\n'
             'print(frozen >= 20000, gc.is_tracked(later[0]), gc.get_freeze_count() == frozen)\n')
    out = subprocess.run([sys.executable, '-c', child], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out == ['True', 'True', 'True'], out


def test_steal_is_read_per_cpu_from_proc_stat():
    steal = realtime.read_steal()
    if not os.path.exists('/proc/stat'):
        assert steal is None
        return
    assert steal is not None and 1 <= len(steal) <= (os.cpu_count() or 1)
    assert all(value >= 0.0 for value in steal)


def test_the_steal_meter_reports_the_most_one_cpu_lost_over_the_window():
    now = [0.0]
    readings = iter([[1.0, 2.0], [1.0, 2.0], [1.02, 2.0], [1.02, 2.09], [1.02, 2.09]])
    meter = realtime.StealMeter(read=lambda: next(readings), clock=lambda: now[0])
    assert meter.stolen(0.5, refresh=False) == 0.0          # no samples yet
    for at in (0.0, 0.2, 0.4, 0.6):
        now[0] = at
        meter.sample()
    # From the newest sample at least 0.3 s older (t=0.2) to t=0.6: cpu1 lost 90 ms.
    assert abs(meter.stolen(0.3, refresh=False) - 0.09) < 1e-9
    # A window longer than the record: from the oldest sample.
    assert abs(meter.stolen(5.0, refresh=False) - 0.09) < 1e-9
    now[0] = 0.8
    assert meter.stolen(0.1) == 0.0                          # refreshed: nothing since t=0.6


def test_a_platform_without_steal_reports_none_stolen():
    meter = realtime.StealMeter(read=lambda: None)
    meter.sample()
    assert meter.stolen(1.0) == 0.0


def test_the_steal_note_names_the_stall_only_past_its_threshold():
    assert realtime.steal_note(0.005) == ''
    note = realtime.steal_note(0.1)
    assert '100 ms' in note and 'steal' in note and note.startswith('; ')


def test_a_stale_fault_is_annotated_with_the_steal_before_it_and_others_are_not():
    now = [0.0]
    steal = [[1.0, 2.0]]
    meter = realtime.StealMeter(read=lambda: list(steal[0]), clock=lambda: now[0])
    meter.sample()
    now[0], steal[0] = 0.2, [1.0, 2.06]
    # Stale timeout 0.1 s, samples every 0.05 s: 60 ms is past half the timeout.
    text = meter.annotate('force data stale: 0.101 s old', 0.1, 0.05)
    assert text.startswith('force data stale: 0.101 s old; meanwhile the host took 60 ms')
    assert meter.values() == {'host_steal_ms': 60, 'fault_host_steal_ms': 60}
    # Not a stale fault: as it is, and no steal kept for it.
    assert meter.annotate('e-stop', 0.1, 0.05) == 'e-stop' and meter.at_fault == 0.0
    assert meter.annotate('', 0.1, 0.05) == ''
    # Below half the stale timeout: measured and kept, but not named.
    now[0], steal[0] = 0.4, [1.0, 2.09]
    fault = 'force data stale: 0.1 s old'
    assert meter.annotate(fault, 0.1, 0.05) == fault
    assert abs(meter.at_fault - 0.03) < 1e-9


def test_a_gap_in_the_sampling_makes_the_steal_unknown_not_larger():
    now = [0.0]
    steal = [[1.0]]
    meter = realtime.StealMeter(read=lambda: list(steal[0]), clock=lambda: now[0])
    meter.sample()
    now[0], steal[0] = 3.0, [2.0]   # a sampler held up for 3 s: that steal is not this window's
    assert meter.stolen(0.3) == 0.0
