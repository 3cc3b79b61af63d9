"""The force controller's rules around its loop, without ROS: each decision its node tests make.

The node tests (test/nodes/test_force_controller.py) hold the same promises end to end, on a
motor pty; these hold each rule by itself, with fakes for the link and the clock.
"""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

import pytest

from softgrip_ros.control import rules
from softgrip_ros.control.force_pd import ForceLoop, LoopOutput, LoopState, PdLaw, PdTerms
from softgrip_ros.devices.health import Level
from softgrip_ros.devices.link import LinkState

T = 0.002  # s: the loop's period at 500 Hz
#: The node's defaults, as a full parameter set (nodes/force_controller.py PARAMETERS).
VALUES = {'min_output': -10.0, 'max_output': 45.0, 'setpoint': 0.0, 'newtons_per_unit': 60.0,
          'kp': 0.5, 'kd': 0.0, 'ki': 0.0, 'feed_forward': 1.0, 'derivative_cutoff': 20.0,
          'slew_rate': 2000.0, 'setpoint_rate': 150.0, 'stale_timeout': 0.05,
          'max_force': 50.0}


def link(state=LinkState.CONNECTED, last_error=''):
    """Return a stand-in for a DeviceLink: its state and last error."""
    return SimpleNamespace(state=state, stats=SimpleNamespace(last_error=last_error))


def running_loop() -> ForceLoop:
    loop = ForceLoop(PdLaw())
    assert loop.enable()[0]
    return loop


# Ticks -------------------------------------------------------------------------------------

def test_ticks_come_a_period_apart_and_not_before():
    ticks = rules.TickSchedule(500.0, 10.0)
    assert ticks.remaining(10.0) == pytest.approx(T)
    assert ticks.take(10.0 + T / 2) is None
    assert ticks.take(10.0 + T) == pytest.approx(0.0)
    assert ticks.next_tick == pytest.approx(10.0 + 2 * T)
    assert ticks.remaining(11.0) == 0.0  # due: no wait


def test_a_late_tick_keeps_the_grid_and_one_far_behind_starts_it_again():
    ticks = rules.TickSchedule(500.0, 10.0)
    assert ticks.take(10.0 + 1.5 * T) == pytest.approx(0.5 * T)  # late, and counted so
    assert ticks.next_tick == pytest.approx(10.0 + 2 * T)         # the next on the grid
    # Ten periods behind: no race through the missed ticks, a new grid from now.
    now = 10.0 + 12 * T
    assert ticks.take(now) == pytest.approx(10 * T)
    assert ticks.next_tick == pytest.approx(now + T)


class FakeThread:
    """Drives run_loop by hand: a clock, scripted inputs, and a record of what it did."""

    def __init__(self, wakes: list[tuple[float, bool, bool]]) -> None:
        # Each wake: (time it comes, a force sample came, a command came).
        self.wakes = list(wakes)
        self.now = 0.0
        self.stop = threading.Event()
        self.steps: list[tuple[float, bool]] = []
        self.late: list[float] = []
        self.failures: list[tuple[str, bool]] = []
        self._commanded = False
        self.fail_inputs_at: set[int] = set()
        self.fail_step_at: set[int] = set()
        self.waits = 0

    def take_inputs(self, timeout: float) -> bool:
        self.waits += 1
        if not self.wakes:
            self.stop.set()
            return False
        when, sample, command = self.wakes.pop(0)
        self.now = when
        self._commanded = command
        if self.waits in self.fail_inputs_at:
            raise RuntimeError('wait set broke')
        return sample

    def commanded(self) -> bool:
        commanded, self._commanded = self._commanded, False
        return commanded

    def step(self, woken_by_sample: bool) -> None:
        self.steps.append((self.now, woken_by_sample))
        if len(self.steps) in self.fail_step_at:
            raise RuntimeError('a bug in the step')

    def run(self) -> None:
        rules.run_loop(rules.TickSchedule(500.0, 0.0), self.stop, self.take_inputs,
                       self.commanded, self.step,
                       lambda exc, in_step: self.failures.append((str(exc), in_step)),
                       self.late.append, clock=lambda: self.now)


def test_the_loop_steps_on_each_tick_and_at_once_on_a_sample_or_a_command():
    fake = FakeThread([(T, False, False),           # the tick
                       (1.2 * T, True, False),      # a sample between ticks: a step now
                       (1.5 * T, False, True),      # a setpoint or e-stop: a step now
                       (1.7 * T, False, False),     # woken for nothing (the stop): no step
                       (2 * T, False, False)])      # the next tick
    fake.run()
    assert fake.steps == [(T, False), (1.2 * T, True), (1.5 * T, False), (2 * T, False)]
    assert fake.late == pytest.approx([0.0, 0.0])   # one lateness per tick, none per input


def test_a_bug_in_the_inputs_or_the_step_is_reported_and_the_ticks_go_on():
    fake = FakeThread([(T, False, False), (2 * T, False, False), (3 * T, False, False),
                       (4 * T, False, False)])
    fake.fail_inputs_at = {2}
    fake.fail_step_at = {1}
    fake.run()
    assert fake.failures == [('a bug in the step', True), ('wait set broke', False)]
    # Every tick still stepped (and so wrote a command): the failed wait's tick too.
    assert [t for t, _ in fake.steps] == pytest.approx([T, 2 * T, 3 * T, 4 * T])


def test_the_stop_ends_the_loop_without_a_step():
    fake = FakeThread([(T, True, True)])
    fake.stop.set()
    fake.run()
    assert fake.steps == [] and fake.waits == 0


def test_recent_keeps_a_bounded_record_and_its_p99():
    record = rules.Recent(most=10)
    for k in range(11):
        record.add(float(k))
    assert record == [float(k) for k in range(5, 11)]  # the older half dropped
    assert rules.Recent().p99() == 0.0
    many = rules.Recent()
    for k in range(1000):
        many.add(k * 1e-6)
    assert many.p99() == pytest.approx(sorted(many[-500:])[494])


# Arming ------------------------------------------------------------------------------------

def test_enabling_is_refused_without_a_link_or_a_sample_and_by_the_e_stop():
    loop = ForceLoop(PdLaw())
    arming = rules.Arming(loop)
    assert arming.enable(link(LinkState.DISCONNECTED, 'no such port'), True, '/f') == (
        False, 'the motor link is down: no such port')
    assert arming.enable(link(), False, '/cell/force') == (
        False, 'no force sample yet on /cell/force: is its load cell running?')
    loop.set_estop(True)
    assert arming.enable(link(), True, '/f') == (False, 'the e-stop is set: release it first')
    assert loop.state is LoopState.DISABLED
    loop.set_estop(False)
    assert arming.enable(link(), True, '/f') == (True, 'enabled: the command ramps from zero')
    assert loop.state is LoopState.RUNNING


def test_a_lost_link_trips_a_running_loop_and_holds_until_the_next_enable():
    loop = running_loop()
    arming = rules.Arming(loop)
    arming.lose_link()
    arming.before_step()
    assert loop.state is LoopState.FAULT and loop.fault == 'motor link lost'
    assert loop.step(10.0, (1.0, 5.0), 1.0).command == 0.0
    # Reconnected: still lost (and the loop still tripped) until an enable clears it.
    arming.before_step()
    assert arming.link_lost and loop.state is LoopState.FAULT
    assert arming.enable(link(), True, '/f')[0] and not arming.link_lost
    arming.before_step()
    assert loop.state is LoopState.RUNNING


def test_a_link_lost_while_an_enable_looks_at_it_still_trips_the_loop():
    # The flag is cleared before the link is looked at: a loss reported in between is kept.
    loop = ForceLoop(PdLaw())
    arming = rules.Arming(loop)

    class LosingLink:
        stats = SimpleNamespace(last_error='')

        @property
        def state(self):
            arming.lose_link()  # the link's thread reports the loss just now
            return LinkState.CONNECTED
    assert arming.enable(LosingLink(), True, '/f')[0]
    arming.before_step()
    assert loop.state is LoopState.FAULT and loop.fault == 'motor link lost'


def test_a_disabled_loop_is_not_tripped_by_a_lost_link():
    loop = ForceLoop(PdLaw())
    arming = rules.Arming(loop)
    arming.lose_link()
    arming.before_step()
    assert loop.state is LoopState.DISABLED and loop.trips == 0


def test_a_disable_zeroes_the_next_command_and_an_enable_clears_a_lost_link_only_when_asked():
    loop = running_loop()
    arming = rules.Arming(loop)
    loop.step(10.0, (1.0, 5.0), 1.0)
    assert loop.step(10.0, (1.01, 5.0), 1.01).command != 0.0
    loop.disable()  # what ~/enable false does, under the lock the step takes
    out = loop.step(10.0, (1.012, 5.0), 1.012)
    assert out.command == 0.0 and out.state is LoopState.DISABLED
    assert rules.state_values(out, 10.0, (1.012, 5.0))[3] == 0.0
    arming.lose_link()  # a disable leaves a lost link lost: only an enable clears it
    assert arming.link_lost


def test_the_events_thread_runs_one_priority_below_the_loop():
    assert rules.events_priority(0) == 0
    assert rules.events_priority(40) == 39
    assert rules.events_priority(1) == 1  # the lowest there is


# Setpoints and parameter sets --------------------------------------------------------------

@pytest.mark.parametrize('wanted, expected, clamped', [
    (30.0, 30.0, False), (70.0, 45.0, True), (-20.0, -10.0, True), (45.0, 45.0, False)])
def test_a_topic_setpoint_is_clamped_to_the_output_limits(wanted, expected, clamped):
    assert rules.clamp_setpoint(wanted, -10.0, 45.0) == (expected, clamped)


@pytest.mark.parametrize('wanted', [math.nan, math.inf, -math.inf])
def test_a_non_finite_topic_setpoint_is_passed_on_to_trip_the_loop(wanted):
    setpoint, clamped = rules.clamp_setpoint(wanted, -10.0, 45.0)
    assert not clamped and (setpoint == wanted or math.isnan(setpoint) and math.isnan(wanted))
    loop = running_loop()
    assert 'non-finite setpoint' in loop.step(setpoint, (1.0, 5.0), 1.0).fault


def test_a_setpoint_parameter_beyond_the_output_limits_is_refused():
    assert rules.setpoint_out_of_reach(VALUES) == ''
    assert rules.setpoint_out_of_reach({**VALUES, 'setpoint': 45.0}) == ''
    reason = rules.setpoint_out_of_reach({**VALUES, 'setpoint': 80.0})
    assert reason == ('setpoint 80 N is beyond the output limits [-10, 45] N (min_output, '
                      'max_output): the motor cannot make that force')
    # Lowering a limit under the setpoint is refused the same way.
    assert 'beyond the output limits' in rules.parameter_set_refusal(
        {**VALUES, 'setpoint': 30.0, 'max_output': 20.0})


@pytest.mark.parametrize('changes, reason', [
    ({}, ''),
    ({'max_output': 80.0}, "output limits [-10, 80] N exceed the motor's full scale 60 N "
                           '(newtons_per_unit)'),
    ({'min_output': -61.0}, "exceed the motor's full scale"),
    ({'newtons_per_unit': 20.0}, "exceed the motor's full scale"),
    ({'setpoint': math.nan}, 'setpoint must be finite'),
    ({'setpoint': 50.0}, 'beyond the output limits'),
    ({'kp': math.nan}, 'kp must be finite'),
    ({'stale_timeout': 0.0}, 'stale_timeout must be within'),
])
def test_a_parameter_set_that_does_not_fit_together_is_refused_with_its_reason(changes, reason):
    refusal = rules.parameter_set_refusal({**VALUES, **changes})
    assert (refusal == '') if not reason else (reason in refusal), refusal


def test_the_loop_settings_come_from_the_parameter_values_as_floats():
    pd, safety = rules.settings_from({**VALUES, 'kp': 2, 'max_force': 40})
    assert pd.kp == 2.0 and isinstance(pd.kp, float) and pd.max_output == 45.0
    assert safety.max_force == 40.0 and safety.stale_timeout == 0.05
    assert rules.LOOP_NAMES == {'kp', 'kd', 'ki', 'feed_forward', 'derivative_cutoff',
                                'min_output', 'max_output', 'slew_rate', 'setpoint_rate',
                                'stale_timeout', 'max_force'}


# What it reports ---------------------------------------------------------------------------

def test_the_state_holds_the_terms_of_a_step_that_ran_the_law():
    terms = PdTerms(10.0, 5.0, 5.0, 2.5, 0.0, 0.0, 10.0, 12.5)
    out = LoopOutput(12.5, LoopState.RUNNING, '', terms)
    assert rules.state_values(out, 10.0, (1.0, 5.0)) == [10.0, 5.0, 5.0, 12.5, 2.5, 0.0, 0.0,
                                                         10.0]
    assert len(rules.STATE_NAMES) == 8


def test_the_state_of_a_step_that_did_not_run_says_zero_and_nan_for_the_unknown():
    out = LoopOutput(0.0, LoopState.FAULT, 'e-stop', None)
    assert rules.state_values(out, 10.0, (1.0, 5.0)) == pytest.approx(
        [10.0, 5.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0], nan_ok=True)
    values = rules.state_values(out, math.inf, None)  # nothing non-finite but NaN goes out
    assert math.isnan(values[0]) and math.isnan(values[1])


def test_health_is_error_on_a_fault_or_a_lost_link_else_ok():
    loop = ForceLoop(PdLaw())
    assert rules.controller_health(loop, link()) == (Level.OK, 'disabled')
    down = link(LinkState.DISCONNECTED, 'unplugged')
    assert rules.controller_health(loop, down) == (Level.ERROR, 'motor link down: unplugged')
    loop.enable()
    assert rules.controller_health(loop, link()) == (Level.OK, 'running')
    loop.trip('e-stop')
    assert rules.controller_health(loop, down) == (Level.ERROR, 'fault: e-stop')


def test_the_diagnostics_values_name_the_loop_the_motor_and_the_counts():
    loop = ForceLoop(PdLaw())
    parser = SimpleNamespace(stats=SimpleNamespace(as_dict=lambda: {'crc_errors': 2}))
    motor = SimpleNamespace(
        values=lambda: {'link': 'connected', 'commands_written': 7, 'write_failures': 0,
                        'acks': 6, 'last_drive': 0.0},
        link=link(), reader=SimpleNamespace(parser=parser))
    errors = rules.Recent()
    errors.add(0.0004)
    values = rules.controller_values(loop, motor, errors, 0, None, 1, 0)
    assert list(values) == ['state', 'fault', 'trips', 'estop', 'link', 'commands_written',
                            'write_failures', 'acks', 'last_drive', 'period_error_p99_ms',
                            'loop_priority', 'sample_age_s', 'setpoints_clamped',
                            'internal_errors', 'last_error', 'crc_errors']
    assert values['period_error_p99_ms'] == 0.4 and values['loop_priority'] == 'normal'
    assert values['sample_age_s'] == 'never' and values['state'] == 'disabled'
    later = rules.controller_values(loop, motor, errors, 40, 0.0123, 1, 0)
    assert later['loop_priority'] == 40 and later['sample_age_s'] == 0.012


@pytest.mark.parametrize('best_effort, policy, said', [
    ([], 'durability', ''),       # a volatile publisher: the loop's volatile tap hears it
    ([], 'invalid', ''),
    (['/ns/pub'], 'durability', 'e-stop publisher /ns/pub on /e cannot reach this controller '
                                '(best effort): publish it reliable'),
    ([], 'reliability', 'e-stop publisher a publisher on /e cannot reach this controller '
                        '(reliability): publish it reliable'),
])
def test_an_e_stop_publisher_that_cannot_reach_the_controller_is_named(best_effort, policy,
                                                                       said):
    assert rules.estop_unreachable('/e', best_effort, policy) == said


def test_a_setpoint_not_given_again_within_setpoint_timeout_becomes_zero_until_a_new_one():
    watch = rules.SetpointWatch(0.0, 1.0, now=0.0)
    assert watch.current(100.0) == 0.0 and watch.timeouts == 0   # zero never times out
    watch.refresh(12.0, now=100.0)
    assert watch.current(100.9) == 12.0 and watch.silent_for(100.9) is None
    watch.refresh(12.0, now=101.0)   # the same setpoint again is a refresh
    assert watch.current(101.9) == 12.0
    assert watch.current(102.1) == 0.0 and watch.silent_for(102.1) == pytest.approx(1.1)
    assert watch.current(105.0) == 0.0 and watch.timeouts == 1   # one timeout, counted once
    assert watch.given == 12.0
    watch.refresh(8.0, now=105.0)
    assert watch.current(105.5) == 8.0 and watch.silent_for(105.5) is None
    assert watch.current(106.5) == 0.0 and watch.timeouts == 2


def test_with_setpoint_timeout_zero_a_setpoint_holds_for_ever():
    watch = rules.SetpointWatch(30.0, 0.0, now=0.0)
    assert watch.current(1e6) == 30.0 and watch.silent_for(1e6) is None
    watch.timeout = 2.0   # set at run time: from then on it counts
    assert watch.current(1e6) == 0.0 and watch.timeouts == 1


def test_a_timed_out_setpoint_never_comes_back_by_itself():
    watch = rules.SetpointWatch(0.0, 1.0, now=0.0)
    watch.refresh(5.0, now=0.0)
    assert watch.current(2.0) == 0.0
    # Neither a longer timeout nor none at all brings the old force back: only a new setpoint.
    for timeout in (10.0, 0.0):
        watch.timeout = timeout
        assert watch.current(2.5) == 0.0 and watch.silent_for(2.5) == pytest.approx(2.5)
    watch.refresh(5.0, now=3.0)
    assert watch.current(3.1) == 5.0 and watch.timeouts == 1


def test_a_non_finite_setpoint_is_passed_on_to_trip_the_loop_however_old():
    watch = rules.SetpointWatch(0.0, 1.0, now=0.0)
    watch.refresh(math.nan, now=0.0)
    assert math.isnan(watch.current(100.0)) and watch.timeouts == 0


def test_a_running_loop_whose_setpoint_timed_out_is_a_warning_naming_the_timeout():
    loop = ForceLoop(PdLaw())
    loop.enable()
    link = SimpleNamespace(state=LinkState.CONNECTED)
    assert rules.controller_health(loop, link) == (Level.OK, 'running')
    level, text = rules.controller_health(loop, link, 1.0)
    assert level is Level.WARN and text == ('running at 0 N: no setpoint for over 1 s '
                                            '(setpoint_timeout)')
