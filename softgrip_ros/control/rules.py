"""The force controller's rules around its loop, in pure Python (no rclpy).

The node (nodes/force_controller.py) holds the parameters, topics and threads, and asks this
module each question it meets:

* when to step: :class:`TickSchedule`, the ticks at ``rate`` with their catch-up rule, and
  :func:`run_loop`, the loop thread's round of waiting, stepping and surviving its own bugs;
* when the loop may run on the motor: :class:`Arming`, the enable rule and the lost-link trip;
* where a setpoint may lie and which parameter sets fit together: :func:`clamp_setpoint`,
  :func:`setpoint_out_of_reach`, :func:`parameter_set_refusal`;
* how long a setpoint holds without its source: :class:`SetpointWatch`, the partition policy
  (``setpoint_timeout``, docs/DEPLOYMENT.md);
* at which priority its threads run: :func:`events_priority`;
* what it reports: :func:`state_values` for ``~/state``, :func:`controller_health` and
  :func:`controller_values` for /diagnostics, :class:`Recent` for the period errors and
  latencies it keeps, and :func:`estop_unreachable` for an e-stop publisher it cannot hear.

The loop itself, with its safety checks, is control/force_pd.py; the motor, control/motor.py.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import math
import threading
import time
from typing import Any

from softgrip_ros.control.force_pd import (
    PD_PARAMETERS,
    SAFETY_PARAMETERS,
    ForceLoop,
    LoopOutput,
    LoopState,
    PdSettings,
    SafetySettings,
)
from softgrip_ros.control.motor import Motor
from softgrip_ros.control.realtime import PRIORITY_RANGE
from softgrip_ros.devices.health import Level
from softgrip_ros.devices.link import DeviceLink, LinkState
from softgrip_ros.errors import ConfigError

#: The loop's parameters (control/force_pd.py): those that may change its settings.
LOOP_PARAMETERS = (*PD_PARAMETERS, *SAFETY_PARAMETERS)
LOOP_NAMES = frozenset(p.name for p in LOOP_PARAMETERS)
#: The entries of ``~/state`` (sensor_msgs/JointState), by name, all in N.
STATE_NAMES = ('setpoint', 'measured', 'error', 'command', 'p', 'd', 'i', 'feed_forward')


def events_priority(loop_priority: int) -> int:
    """Return the SCHED_FIFO priority of the loop's inputs: one below the loop's (0: none).

    The inputs (the events thread, the middleware's threads) stay above every normal thread
    and every load cell, while the loop thread alone holds the top priority: a tick never
    waits for a thread of its own process to block.
    """
    return max(loop_priority - 1, PRIORITY_RANGE[0]) if loop_priority else 0


class TickSchedule:
    """The loop's ticks, one period apart on a monotonic clock (s).

    A late tick is taken as soon as it can be, and the next one stays on the grid, so the rate
    holds on average. More than a period behind, the grid starts again from now: racing through
    the missed ticks would only step again and again on the same data.
    """

    def __init__(self, rate: float, now: float) -> None:
        self.period = 1.0 / rate
        self.next_tick = now + self.period

    def remaining(self, now: float) -> float:
        """Return how long (s) to wait for the next tick; 0.0 once it is due."""
        return max(self.next_tick - now, 0.0)

    def take(self, now: float) -> float | None:
        """Take the tick if it is due at ``now``, returning how late it came (s); else None."""
        if now < self.next_tick:
            return None
        lateness = now - self.next_tick
        self.next_tick += self.period
        if now - self.next_tick > self.period:
            self.next_tick = now + self.period
        return lateness


def run_loop(ticks: TickSchedule, stop: threading.Event, take_inputs: Callable[[float], bool],
             commanded: Callable[[], bool], step: Callable[[bool], None],
             failed: Callable[[Exception, bool], None], late: Callable[[float], None],
             clock: Callable[[], float] = time.monotonic) -> None:
    """Run the loop until ``stop`` is set: a step on each tick, and one at once on an input.

    ``take_inputs(timeout)`` waits up to ``timeout`` s for an input, takes what came and says
    whether a force sample did; ``commanded()`` says whether a setpoint or an e-stop came
    meanwhile (and forgets it); ``step(woken_by_sample)`` decides and writes one command;
    ``late(s)`` hears how late each tick came. ``failed(exc, in_step)`` hears a bug in
    ``take_inputs`` (False) or ``step`` (True): either way the ticks go on, so the loop keeps
    writing commands (zeros, once the bug has tripped it).
    """
    while not stop.is_set():
        try:
            woken_by_sample = take_inputs(ticks.remaining(clock()))
        except Exception as exc:
            woken_by_sample = False
            failed(exc, False)
            stop.wait(ticks.remaining(clock()))  # the inputs lost: wait for the tick instead
        if stop.is_set():
            break
        woken_by_command = commanded()
        lateness = ticks.take(clock())
        if lateness is None and not (woken_by_sample or woken_by_command):
            continue  # woken for something else (the stop): no step
        if lateness is not None:
            late(lateness)
        try:
            step(woken_by_sample)
        except Exception as exc:
            failed(exc, True)


class Recent(list):
    """A record of the latest values: past ``most`` entries, the older half is dropped."""

    def __init__(self, most: int = 5000) -> None:
        super().__init__()
        self.most = most

    def add(self, value: float) -> None:
        """Append ``value``, keeping the record bounded."""
        self.append(value)
        if len(self) > self.most:
            del self[:self.most // 2]

    def p99(self, last: int = 500) -> float:
        """Return the 99th percentile of the ``last`` values (0.0 when there are none)."""
        ordered = sorted(self[-last:])
        return ordered[int(0.99 * (len(ordered) - 1))] if ordered else 0.0


class Arming:
    """When the loop may run on the motor's link: the enable rule and the lost-link trip.

    A lost link (the link says so, or an armed command did not go out) trips a running loop on
    its next step and counts as lost until the next enable: a link that comes back arms nothing
    by itself.
    """

    def __init__(self, loop: ForceLoop) -> None:
        self.loop = loop
        self.link_lost = False

    def lose_link(self) -> None:
        """Note a lost link: the loop trips on its next step."""
        self.link_lost = True

    def before_step(self) -> None:
        """Trip a running loop whose link was lost since it was enabled."""
        if self.link_lost and self.loop.state is LoopState.RUNNING:
            self.loop.trip('motor link lost')

    def enable(self, link: DeviceLink, have_sample: bool, force_topic: str) -> tuple[bool, str]:
        """Enable the loop if it can run; return (enabled, the answer's message).

        Refused while the link is down, and before any force sample (enabling then would only
        trip on the first step); the loop refuses while the e-stop is set.
        """
        # Cleared before the link is looked at: a loss reported after that sets it again, and
        # the loop trips on its next step.
        self.link_lost = False
        if link.state is not LinkState.CONNECTED:
            return False, f'the motor link is down: {link.stats.last_error}'
        if not have_sample:
            return False, f'no force sample yet on {force_topic}: is its load cell running?'
        return self.loop.enable()


def clamp_setpoint(wanted: float, low: float, high: float) -> tuple[float, bool]:
    """Return the setpoint to follow for a requested one, and whether it was clamped.

    A finite request beyond [low, high] is clamped to it. A non-finite one is passed on as it
    is: the loop trips on it (and says so) rather than quietly following a substitute.
    """
    if not math.isfinite(wanted):
        return wanted, False
    setpoint = min(max(wanted, low), high)
    return setpoint, setpoint != wanted


def setpoint_out_of_reach(values: Mapping[str, Any]) -> str:
    """Return why ``values['setpoint']`` is outside the output limits, or '' when within.

    The loop cannot hold a force its motor is not allowed to make: a setpoint parameter beyond
    [min_output, max_output] is refused rather than left to saturate silently.
    """
    low, high, setpoint = values['min_output'], values['max_output'], values['setpoint']
    if low <= setpoint <= high:
        return ''
    return (f'setpoint {setpoint:g} N is beyond the output limits [{low:g}, {high:g}] N '
            '(min_output, max_output): the motor cannot make that force')


class SetpointWatch:
    """The setpoint in force, and the partition policy: one its source stopped refreshing ends.

    ``timeout`` (s; 0: never) is ``setpoint_timeout``. A nonzero setpoint that has not been
    given again (on ``~/setpoint`` or as the parameter) for longer than that becomes 0 N: the
    loop, still running, ramps its force down at ``setpoint_rate`` and holds zero until a new
    setpoint comes. Thread-safe: the events thread refreshes, the loop thread reads.
    """

    def __init__(self, setpoint: float, timeout: float, now: float) -> None:
        self.timeout = timeout
        self._given = (float(setpoint), now)  # one tuple: read and replaced whole
        self.timeouts = 0                      # setpoints ended by their source's silence
        self._ended: tuple[float, float] | None = None

    def refresh(self, setpoint: float, now: float) -> None:
        """Take a setpoint (N) given at ``now`` (s, monotonic), new or the same again."""
        self._given = (float(setpoint), now)

    @property
    def given(self) -> float:
        """Return the setpoint last given (N), whether or not it has timed out since."""
        return self._given[0]

    def current(self, now: float) -> float:
        """Return the setpoint in force at ``now`` (N): 0.0 once a nonzero one has timed out.

        A timed-out setpoint stays ended until a new one is given, whatever ``timeout``
        becomes meanwhile: a longer timeout, or 0, never brings the old force back. A
        non-finite setpoint is passed on as it is, for the loop to trip on.
        """
        setpoint, at = given = self._given
        if self._ended is given:
            return 0.0
        if (self.timeout <= 0.0 or setpoint == 0.0 or not math.isfinite(setpoint)
                or now - at <= self.timeout):
            return setpoint
        self._ended = given
        self.timeouts += 1
        return 0.0

    def silent_for(self, now: float) -> float | None:
        """Return how long (s) the source of a timed-out setpoint has been silent, else None."""
        given = self._given
        return now - given[1] if self._ended is given else None


def settings_from(values: Mapping[str, Any]) -> tuple[PdSettings, SafetySettings]:
    """Return the loop's settings from the controller's parameter values (ConfigError if bad)."""
    return (PdSettings(**{p.name: float(values[p.name]) for p in PD_PARAMETERS}),
            SafetySettings(**{p.name: float(values[p.name]) for p in SAFETY_PARAMETERS}))


def parameter_set_refusal(values: Mapping[str, Any]) -> str:
    """Return why a whole set of the controller's parameter values does not fit, or ''.

    Each value has passed its own range already; what is left is whether they fit together:
    the loop's settings, output limits within the motor's full scale (``newtons_per_unit``),
    and a finite setpoint within the output limits.
    """
    try:
        settings_from(values)
    except ConfigError as exc:
        return str(exc)
    low, high, full_scale = values['min_output'], values['max_output'], values['newtons_per_unit']
    if high > full_scale or -low > full_scale:
        return (f"output limits [{low:g}, {high:g}] N exceed the motor's full scale "
                f'{full_scale:g} N (newtons_per_unit)')
    if not math.isfinite(values['setpoint']):
        return 'setpoint must be finite'
    return setpoint_out_of_reach(values)


def state_values(out: LoopOutput, setpoint: float,
                 sample: tuple[float, float] | None) -> list[float]:
    """Return one step's ``~/state`` entries (:data:`STATE_NAMES`), NaN for what is unknown.

    A step that ran the law reports its terms; one that did not (disabled, or tripped) reports
    the setpoint asked for, the latest measurement and a zero command.
    """
    if out.terms is not None:
        t = out.terms
        values = [t.setpoint, t.measured, t.error, out.command, t.p, t.d, t.i, t.feed_forward]
    else:
        values = [setpoint, sample[1] if sample else math.nan, math.nan, 0.0, 0.0, 0.0, 0.0,
                  0.0]
    return [float(v) if math.isfinite(v) else math.nan for v in values]


def controller_health(loop: ForceLoop, link: DeviceLink,
                      timed_out_after: float | None = None) -> tuple[Level, str]:
    """Return the controller's diagnostics level and message: a fault or a lost link is ERROR.

    ``timed_out_after`` is the ``setpoint_timeout`` (s) a running loop's setpoint ran out
    after, None while it has not: that is WARN (one text however long, so the diagnostics
    gate does not send it anew at every check).
    """
    if loop.state is LoopState.FAULT:
        return Level.ERROR, f'fault: {loop.fault}'
    if link.state is LinkState.DISCONNECTED:
        return Level.ERROR, f'motor link down: {link.stats.last_error}'
    if loop.state is LoopState.DISABLED:
        return Level.OK, 'disabled'
    if timed_out_after is not None:
        return Level.WARN, (f'running at 0 N: no setpoint for over {timed_out_after:g} s '
                            '(setpoint_timeout)')
    return Level.OK, 'running'


def controller_values(loop: ForceLoop, motor: Motor, period_errors: Recent, loop_priority: int,
                      sample_age: float | None, setpoints_clamped: int,
                      internal_errors: int) -> dict[str, object]:
    """Return the controller's diagnostics values: the loop's, the motor's, the node's counts.

    Last, what the driver's acknowledgements held that was dropped (bad CRC, garbage, a
    non-finite value): counted, never used.
    """
    return {'state': loop.state.value, 'fault': loop.fault, 'trips': loop.trips,
            'estop': loop.estop, **motor.values(),
            'period_error_p99_ms': round(period_errors.p99() * 1e3, 3),
            'loop_priority': loop_priority or 'normal',
            'sample_age_s': 'never' if sample_age is None else round(sample_age, 3),
            'setpoints_clamped': setpoints_clamped, 'internal_errors': internal_errors,
            'last_error': motor.link.stats.last_error,
            **motor.reader.parser.stats.as_dict()}


def estop_unreachable(topic: str, best_effort: list[str], policy: str) -> str:
    """Return what to say about e-stop publishers that cannot reach the controller, or ''.

    ``best_effort`` names the best-effort publishers on ``topic``, which reach neither e-stop
    subscription; ``policy`` is the QoS policy the middleware says a publisher failed on
    (lower case). A failed durability alone is a volatile publisher, which the loop's own
    volatile subscription hears: nothing to say then.
    """
    if not best_effort and policy in ('durability', 'invalid'):
        return ''
    names = ', '.join(best_effort) or 'a publisher'
    return (f'e-stop publisher {names} on {topic} cannot reach this controller '
            f'({"best effort" if best_effort else policy}): publish it reliable')
