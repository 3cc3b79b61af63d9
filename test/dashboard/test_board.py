"""The dashboard's board: decimated frames, gaps for silent streams, and versioned state."""

from __future__ import annotations

import threading

import pytest

from softgrip_ros.dashboard.board import CHARTS, SERIES_KEYS, Board, describe_event


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_frame_holds_the_newest_value_of_each_series_and_gaps_for_silent_ones():
    clock = Clock()
    board = Board(window=2.0, rate=10.0, stale=0.5, clock=clock)
    for value in (1.0, 2.0, 3.0):   # a fast stream: only the newest reaches the frame
        board.update({'grasp.measured': value})
    board.update({'push.measured': float('nan')})
    frame = board.tick()
    values = dict(zip(SERIES_KEYS, frame.values))
    assert values['grasp.measured'] == 3.0
    assert values['push.measured'] is None          # non-finite: a gap, never NaN in JSON
    assert values['imu.roll'] is None               # never heard of: a gap
    clock.now += 0.6
    frame = board.tick()
    assert dict(zip(SERIES_KEYS, frame.values))['grasp.measured'] is None  # gone silent
    assert frame.seq == 2 and frame.as_json()[:2] == [2, 1000.6]


def test_the_board_keeps_only_its_window_of_frames():
    clock = Clock()
    board = Board(window=2.0, rate=10.0, clock=clock)
    for _ in range(50):
        clock.now += 0.1
        board.tick()
    kept = board.frames_after(0)
    assert [f.seq for f in kept] == list(range(31, 51))
    assert [f.seq for f in board.frames_after(48)] == [49, 50]


def test_every_chart_series_has_a_frame_slot_and_the_layout_lists_them():
    board = Board()
    layout = board.layout()
    assert layout['keys'] == list(SERIES_KEYS)
    assert {s['key'] for c in layout['charts'] for s in c['series']} == set(SERIES_KEYS)
    assert [c['id'] for c in layout['charts']] == [c.id for c in CHARTS]
    with pytest.raises(KeyError):
        board.update({'no.such.series': 1.0})


def test_state_changes_bump_the_version_and_repeats_do_not():
    clock = Clock()
    board = Board(clock=clock)
    version, _ = board.state()
    board.set_diagnostic('softgrip imu_driver', 0, 'streaming')
    v1, state = board.state()
    assert v1 > version and state['diagnostics']['softgrip imu_driver']['level'] == 'OK'
    clock.now += 1.0
    board.set_diagnostic('softgrip imu_driver', 0, 'streaming')   # the same, a second later
    v2, state = board.state()
    assert v2 == v1 and state['diagnostics']['softgrip imu_driver']['received'] == 1001.0
    board.set_diagnostic('softgrip imu_driver', 2, 'link down')
    board.set_controller('grasp_force_controller', state='running')
    board.set_controller('grasp_force_controller', state='running')
    board.set_state('estop', True)
    v3, state = board.state()
    assert v3 == v2 + 3
    assert state['diagnostics']['softgrip imu_driver']['level'] == 'ERROR'
    assert state['controllers'] == {'grasp_force_controller': {'state': 'running'}}
    with pytest.raises(KeyError):
        board.set_state('diagnostics', {})


def test_a_waiting_reader_wakes_on_a_tick_and_on_close():
    board = Board()
    version, _ = board.state()
    result = {}

    def reader() -> None:
        result['first'] = board.wait(0, version, timeout=10.0)
        result['second'] = board.wait(1, version, timeout=10.0)

    thread = threading.Thread(target=reader)
    thread.start()
    board.set_state('trial', 'short: recording at F1 = 2 N')
    board.tick()
    board.close()
    thread.join(timeout=10.0)
    frames, state = result['first']
    assert [f.seq for f in frames] == [1] and state[1]['trial'] == 'short: recording at F1 = 2 N'
    assert result['second'][0] == [] and board.closed


@pytest.mark.parametrize('event, text', [
    ({'kind': 'hold', 'configuration': 'd20', 'attempt': 1, 'value': 2.0},
     'd20: held F1 = 2 N (attempt 1)'),
    ({'kind': 'set_grasp', 'configuration': 'd20', 'attempt': 2, 'value': 30.0},
     'd20: grasp to 30 N (attempt 2)'),
    ({'kind': 'trial_failed', 'reason': 'a controller tripped'}, 'failed: a controller tripped'),
    ({'kind': 'trial_end', 'completed': ['d20']}, 'finished'),
    ({'kind': 'hold'}, 'hold'),                      # no value: the step, not a traceback
    ({'kind': 'something_new', 'configuration': 'd20'}, 'd20: something new'),
    ({'kind': 'odd {0} {value}'}, 'odd {0} {value}'),   # never formatted: no traceback
])
def test_trial_events_read_as_one_line(event, text):
    assert describe_event(event) == text


def test_non_finite_state_values_become_none_so_the_page_can_parse_them():
    board = Board()
    board.set_state('stiffness', [[float('nan'), 1.0], [float('inf'), 2.0]])
    board.set_controller('grasp_force_controller', measured=float('-inf'))
    _, state = board.state()
    assert state['stiffness'] == [[None, 1.0], [None, 2.0]]
    assert state['controllers']['grasp_force_controller']['measured'] is None


def test_a_board_refuses_a_window_rate_or_staleness_that_is_not_positive():
    for bad in ({'window': 0.0}, {'rate': -1.0}, {'stale': 0.0}):
        with pytest.raises(ValueError):
            Board(**bad)
