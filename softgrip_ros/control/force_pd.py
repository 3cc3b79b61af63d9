"""The force loop's core: a PD law on the load cell's force, and a state machine keeping it safe.

Pure Python (no rclpy); the force-controller node wires it to topics and the motor's link.

:class:`PdLaw` computes an actuator force (N) from a setpoint and a measured force:

* feed-forward ``feed_forward * setpoint`` (a force actuator's command is roughly its force),
  plus ``kp * error``, minus ``kd`` times the derivative of the *measurement* (not the error,
  so a setpoint step gives no kick), through a first-order low-pass at ``derivative_cutoff``
  Hz, computed from the samples' own timestamps (a slow or jittery sensor gives no spikes; a
  repeated sample gives no derivative at all);
* an optional integral term (``ki``, off by default) with conditional integration: it stops
  integrating while the output is saturated in the direction the error pushes (anti-windup);
* the setpoint itself ramps at ``setpoint_rate`` (N/s); the output is clamped to
  [``min_output``, ``max_output``] and slewed at ``slew_rate`` (N/s).

:class:`ForceLoop` wraps the law with the safety promises of docs/SAFETY.md: the output is exactly
zero unless the loop is enabled and every check of this step passes, and any failure latches a
fault (with its reason) that only :meth:`ForceLoop.enable` clears. After an enable the ramped
setpoint and the slewed output both start from zero, so the motor never jumps to an old
setpoint. Checks: a sample at all; not older than ``stale_timeout``; not stamped zero; not
stamped in the future; finite; ``|measured| <= max_force``; a finite setpoint; no e-stop; a
finite output. Nothing non-finite ever leaves :meth:`ForceLoop.step`.

The settings' defaults and ranges are written once, in :data:`PD_PARAMETERS` and
:data:`SAFETY_PARAMETERS`: the node declares them as its parameters, and :class:`PdSettings`
and :class:`SafetySettings` check their values against them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
import enum
import math
from typing import Any

from softgrip_ros.errors import ConfigError
from softgrip_ros.parameters import Param, check_values, defaults

#: How a fault for force data older than stale_timeout begins.
STALE_FAULT = 'force data stale'

#: A sample stamped more than this ahead of the loop's clock is "in the future" (clocks of one
#: machine agree far better; a bigger lead is a wrong clock or a corrupt stamp).
FUTURE_TOLERANCE = 0.002  # s

#: The law's settings as the force-controller node declares them (its defaults are what it
#: ships: config/force_controllers.yaml's grasp controller), and the ranges PdSettings checks.
PD_PARAMETERS = (
    Param('kp', 0.5, 'proportional gain, N per N of error', low=0.0, high=1e4),
    Param('kd', 0.0, 'derivative gain on the measurement, N per N/s', low=0.0, high=1e4),
    Param('ki', 0.0, 'integral gain, N per N*s (0: off)', low=0.0, high=1e4),
    Param('feed_forward', 1.0, 'setpoint feed-forward, N per N', low=0.0, high=2.0),
    Param('derivative_cutoff', 20.0, 'low-pass on the measured derivative, Hz', low=0.1,
          high=1e4),
    Param('min_output', -10.0, 'lowest actuator force, N', low=-1e4, high=0.0),
    Param('max_output', 45.0, 'highest actuator force, N', low=0.0, high=1e4),
    Param('slew_rate', 2000.0, 'output slew limit, N/s', low=1e-3, high=1e7),
    Param('setpoint_rate', 150.0, 'setpoint ramp limit, N/s', low=1e-3, high=1e7),
)
#: The loop's trip limits, likewise for SafetySettings.
SAFETY_PARAMETERS = (
    Param('stale_timeout', 0.05, 'force data older than this: zero and fault, s', low=1e-3,
          high=10.0),
    Param('max_force', 50.0, '|measured force| above this: zero and fault, N', low=1e-3,
          high=1e4),
)
_PD = defaults(PD_PARAMETERS)
_SAFETY = defaults(SAFETY_PARAMETERS)


def _check(spec: tuple[Param, ...], settings: Any) -> None:
    """Raise ConfigError, naming the field, for a setting that is no number or out of range."""
    values: Mapping[str, Any] = {f.name: getattr(settings, f.name) for f in fields(settings)}
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{name} must be a number, got {value!r}')
    check_values(spec, values)


@dataclass(frozen=True)
class PdSettings:
    """Gains (N per N, N per N/s, N per N*s), filter (Hz) and limits (N, N/s); see the module.

    Its defaults and accepted ranges are those of :data:`PD_PARAMETERS`.
    """

    kp: float = _PD['kp']
    kd: float = _PD['kd']
    ki: float = _PD['ki']
    feed_forward: float = _PD['feed_forward']
    derivative_cutoff: float = _PD['derivative_cutoff']
    min_output: float = _PD['min_output']
    max_output: float = _PD['max_output']
    slew_rate: float = _PD['slew_rate']
    setpoint_rate: float = _PD['setpoint_rate']

    def __post_init__(self) -> None:
        _check(PD_PARAMETERS, self)


@dataclass(frozen=True)
class PdTerms:
    """One step of the law, for recording: every value in N."""

    setpoint: float
    measured: float
    error: float
    p: float
    d: float
    i: float
    feed_forward: float
    output: float


class PdLaw:
    """The PD law with its filter, integral, ramp and slew state; see the module docstring."""

    def __init__(self, settings: PdSettings | None = None) -> None:
        self.settings = settings or PdSettings()
        self.reset()

    def reset(self) -> None:
        """Start from rest: ramped setpoint, output and integral at zero, no derivative history."""
        self.ramped_setpoint = 0.0
        self.output = 0.0
        self._integral = 0.0
        self._last_measured: float | None = None
        self._last_stamp: float | None = None
        self._rate = 0.0
        self._last_step: float | None = None

    def step(self, setpoint: float, measured: float, sample_stamp: float, now: float) -> PdTerms:
        """Advance to ``now`` (s) with the newest sample (N, stamped at ``sample_stamp`` s)."""
        s = self.settings
        dt = 0.0 if self._last_step is None else max(now - self._last_step, 0.0)
        self._last_step = now
        # The setpoint ramps; the ramp starts from zero after a reset.
        room = s.setpoint_rate * dt
        self.ramped_setpoint += min(max(setpoint - self.ramped_setpoint, -room), room)
        target = self.ramped_setpoint
        # Derivative of the measurement over the samples' own times, low-passed. A repeated
        # sample (the loop runs faster than the load cell) leaves the estimate as it was.
        if self._last_stamp is not None and sample_stamp > self._last_stamp:
            h = sample_stamp - self._last_stamp
            raw = (measured - self._last_measured) / h
            alpha = 1.0 - math.exp(-2.0 * math.pi * s.derivative_cutoff * h)
            self._rate += alpha * (raw - self._rate)
        if self._last_stamp is None or sample_stamp > self._last_stamp:
            self._last_stamp, self._last_measured = sample_stamp, measured
        error = target - measured
        p = s.kp * error
        d = -s.kd * self._rate
        ff = s.feed_forward * target
        unsaturated = ff + p + d + s.ki * self._integral
        # Conditional integration: not while saturated in the direction the error pushes.
        if s.ki > 0.0 and dt > 0.0 and not (
                (unsaturated >= s.max_output and error > 0.0)
                or (unsaturated <= s.min_output and error < 0.0)):
            self._integral += error * dt
        i = s.ki * self._integral
        wanted = min(max(ff + p + d + i, s.min_output), s.max_output)
        step = s.slew_rate * dt
        slewed = min(max(wanted, self.output - step), self.output + step)
        # The limits again after the slew: limits narrowed at run time hold at once (towards
        # zero, the safe way), not at the slew rate.
        self.output = min(max(slewed, s.min_output), s.max_output)
        return PdTerms(target, measured, error, p, d, i, ff, self.output)


class LoopState(enum.Enum):
    """Where the force loop is."""

    DISABLED = 'disabled'
    RUNNING = 'running'
    FAULT = 'fault'


@dataclass(frozen=True)
class SafetySettings:
    """``stale_timeout`` (s) and ``max_force`` (N): beyond either, the loop trips.

    Its defaults and accepted ranges are those of :data:`SAFETY_PARAMETERS`.
    """

    stale_timeout: float = _SAFETY['stale_timeout']
    max_force: float = _SAFETY['max_force']

    def __post_init__(self) -> None:
        _check(SAFETY_PARAMETERS, self)


@dataclass(frozen=True)
class LoopOutput:
    """What one loop step decided: the command (N, exactly 0.0 unless running) and why."""

    command: float
    state: LoopState
    fault: str
    terms: PdTerms | None


class ForceLoop:
    """The safe force loop; see the module docstring. Not thread-safe: one owner steps it."""

    def __init__(self, law: PdLaw, safety: SafetySettings | None = None) -> None:
        self.law = law
        self.safety = safety or SafetySettings()
        self.state = LoopState.DISABLED
        self.fault = ''
        self.estop = False
        self.trips = 0

    def enable(self) -> tuple[bool, str]:
        """Clear a fault and run, from zero; refused while the e-stop is set."""
        if self.estop:
            return False, 'the e-stop is set: release it first'
        self.law.reset()
        self.state, self.fault = LoopState.RUNNING, ''
        return True, 'enabled: the command ramps from zero'

    def disable(self) -> None:
        """Stop: the command is zero from the next step."""
        self.state, self.fault = LoopState.DISABLED, ''
        self.law.reset()

    def trip(self, reason: str) -> None:
        """Latch a fault (the first reason is kept until an enable)."""
        if self.state is not LoopState.FAULT:
            self.trips += 1
            self.state, self.fault = LoopState.FAULT, reason
        self.law.reset()

    def set_estop(self, engaged: bool) -> None:
        """Engage or release the e-stop; engaging it trips the loop."""
        self.estop = bool(engaged)
        if self.estop and self.state is LoopState.RUNNING:
            self.trip('e-stop')

    def _check(self, setpoint: float, sample: tuple[float, float] | None, now: float) -> str:
        if self.estop:
            return 'e-stop'
        if sample is None:
            return 'no force sample yet'
        stamp, measured = sample
        if not math.isfinite(stamp) or stamp <= 0.0:
            return 'force sample stamped zero'
        if stamp > now + FUTURE_TOLERANCE:
            return f'force sample stamped {stamp - now:.3f} s in the future'
        if now - stamp > self.safety.stale_timeout:
            return (f'{STALE_FAULT}: {now - stamp:.3f} s old (stale_timeout '
                    f'{self.safety.stale_timeout:g} s)')
        if not math.isfinite(measured):
            return f'non-finite force measurement {measured!r}'
        if abs(measured) > self.safety.max_force:
            return f'measured force {measured:.2f} N beyond max_force {self.safety.max_force:g} N'
        if not math.isfinite(setpoint):
            return f'non-finite setpoint {setpoint!r}'
        return ''

    def step(self, setpoint: float, sample: tuple[float, float] | None, now: float) -> LoopOutput:
        """Decide this period's command from the setpoint (N) and the newest (stamp s, N)."""
        if self.state is not LoopState.RUNNING:
            return LoopOutput(0.0, self.state, self.fault, None)
        reason = self._check(setpoint, sample, now)
        if reason:
            self.trip(reason)
            return LoopOutput(0.0, self.state, self.fault, None)
        terms = self.law.step(setpoint, sample[1], sample[0], now)
        if not math.isfinite(terms.output):
            self.trip('the control law produced a non-finite output')
            return LoopOutput(0.0, self.state, self.fault, None)
        return LoopOutput(terms.output, self.state, '', terms)
