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
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import math

from softgrip_ros.errors import ConfigError

#: A sample stamped more than this ahead of the loop's clock is "in the future" (clocks of one
#: machine agree far better; a bigger lead is a wrong clock or a corrupt stamp).
FUTURE_TOLERANCE = 0.002  # s


def _finite(name: str, value: float, low: float = -math.inf, high: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f'{name} must be a finite number, got {value!r}')
    if not low <= value <= high:
        raise ConfigError(f'{name} must be in [{low:g}, {high:g}], got {value!r}')
    return float(value)


@dataclass(frozen=True)
class PdSettings:
    """Gains (N per N, N per N/s, N per N*s), filter (Hz) and limits (N, N/s); see the module."""

    kp: float = 0.5
    kd: float = 0.0
    ki: float = 0.0
    feed_forward: float = 1.0
    derivative_cutoff: float = 20.0
    min_output: float = -60.0
    max_output: float = 60.0
    slew_rate: float = 2000.0
    setpoint_rate: float = 200.0

    def __post_init__(self) -> None:
        for name in ('kp', 'kd', 'ki'):
            _finite(name, getattr(self, name), 0.0, 1e4)
        _finite('feed_forward', self.feed_forward, 0.0, 2.0)
        _finite('derivative_cutoff', self.derivative_cutoff, 0.1, 1e4)
        _finite('min_output', self.min_output, -1e4, 0.0)
        _finite('max_output', self.max_output, 0.0, 1e4)
        _finite('slew_rate', self.slew_rate, 1e-3, 1e7)
        _finite('setpoint_rate', self.setpoint_rate, 1e-3, 1e7)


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
    """``stale_timeout`` (s) and ``max_force`` (N): beyond either, the loop trips."""

    stale_timeout: float = 0.05
    max_force: float = 50.0

    def __post_init__(self) -> None:
        _finite('stale_timeout', self.stale_timeout, 1e-3, 10.0)
        _finite('max_force', self.max_force, 1e-3, 1e4)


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
            return (f'force data stale: {now - stamp:.3f} s old (stale_timeout '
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
