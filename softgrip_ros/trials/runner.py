"""The trial runner's logic: a protocol's steps against a rig, with no ROS in it.

:class:`TrialRunner` walks :meth:`Protocol.plan` against a :class:`Rig` (the ROS shell's
:class:`~softgrip_ros.ros_rig.RosRig` implements it over topics and services; tests implement
it in memory). Every step is announced as a trial event; the report later cuts the bag into
holds by these events alone, so a report can be rebuilt from the bag.

Safety: whatever ends a configuration (done, a fault, an error, Ctrl-C), both setpoints go to
zero and both controllers are disabled before anything else happens. A controller that trips
while the grasp closes (seen on a loaded machine, where a load-cell sample arrives late) gets
the configuration restarted from its beginning, at most ``attempts`` times in all; the events
carry the attempt number, and the report uses each configuration's last complete attempt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import time
from typing import Any
from typing import Protocol as Interface

from softgrip_ros.errors import SoftgripError
from softgrip_ros.trials.protocol import Configuration, Protocol, Step

GRASP, PUSH = 'grasp', 'push'
#: How often the runner looks at the rig while it waits (s).
POLL = 0.05
#: Attempts per configuration: on the fake rig at a 2-core machine's margin a controller now
#: and then trips on a late sample (docs/TRIALS.md); on the real rig a trip wants a person.
ATTEMPTS = {'fake': 5, 'rig': 2}


class TrialError(SoftgripError):
    """A trial cannot go on (one line: what and why); the rig has been made safe."""


class TrippedError(Exception):
    """A controller faulted during a configuration; the runner may try it again."""


class TrialInterrupted(KeyboardInterrupt):
    """Ctrl-C, SIGINT or SIGTERM ended the trial; ``unsafe`` lists what could not be made safe."""

    def __init__(self, unsafe: list[str]) -> None:
        super().__init__('interrupted')
        self.unsafe = unsafe


class Rig(Interface):
    """What the runner needs of a rig (real, or fake behind the same nodes)."""

    def configure(self, configuration: Configuration, rig_text: str) -> None:
        """Fit (real) or simulate (fake) the configuration's fingertips; return when ready."""

    def enable(self, controller: str) -> None:
        """Enable one controller (GRASP or PUSH); raise TrialError if it refuses for good."""

    def set_force(self, controller: str, newtons: float) -> None:
        """Send one controller its setpoint (N)."""

    def make_safe(self) -> None:
        """Both setpoints zero, both controllers disabled; must not raise."""

    def grasp_force(self) -> float | None:
        """Return the latest measured grasp force (N), or None if none is fresh."""

    def fault(self) -> str:
        """Return a controller's current fault ('' when none)."""

    def capture_reference(self) -> None:
        """Have the estimator take the present pose as its reference."""

    def event(self, payload: dict[str, Any]) -> None:
        """Publish one trial event (recorded in the bag)."""


@dataclass
class Progress:
    """What the progress bar shows: step i of n, the step, and the time held so far."""

    index: int
    total: int
    step: Step
    attempt: int
    held: float = 0.0


class TrialRunner:
    """Runs a protocol on a rig; see the module docstring."""

    def __init__(self, protocol: Protocol, rig: Rig, rig_texts: dict[str, str], *,
                 attempts: int = 3, progress: Callable[[Progress], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.protocol = protocol
        self.rig = rig
        self.rig_texts = rig_texts
        self.attempts = attempts
        self._progress = progress or (lambda _p: None)
        self._clock = clock
        self._sleep = sleep
        self.completed: list[str] = []

    def run(self) -> None:
        """Run every configuration; the rig is safe on every way out (also KeyboardInterrupt)."""
        plan = self.protocol.plan()
        self.rig.event({'kind': 'trial_start', 'protocol': self.protocol.name,
                        'steps': len(plan)})
        try:
            for configuration in self.protocol.configurations:
                self._configuration(configuration, plan)
        except KeyboardInterrupt:
            self.rig.make_safe()
            self.rig.event({'kind': 'trial_interrupted'})
            raise
        except BaseException as exc:
            self.rig.make_safe()
            self.rig.event({'kind': 'trial_failed', 'reason': str(exc)})
            raise
        self.rig.make_safe()
        self.rig.event({'kind': 'trial_end', 'completed': list(self.completed)})

    def _configuration(self, configuration: Configuration, plan: list[Step]) -> None:
        steps = [(i, s) for i, s in enumerate(plan) if s.configuration is configuration]
        reasons = []
        for attempt in range(1, self.attempts + 1):
            try:
                for index, step in steps:
                    self._step(index, len(plan), step, attempt)
                self.completed.append(configuration.name)
                return
            except TrippedError as exc:
                self.rig.make_safe()
                reasons.append(str(exc))
                self.rig.event({'kind': 'attempt_failed', 'configuration': configuration.name,
                                'attempt': attempt, 'reason': str(exc)})
                self._sleep(1.0)  # let the cube come back to rest before the next grasp
        raise TrialError(f'configuration {configuration.name} failed {self.attempts} times: '
                         + '; '.join(reasons))

    def _announce(self, step: Step, attempt: int, **extra: Any) -> None:
        self.rig.event({'kind': step.kind, 'configuration': step.configuration.name,
                        'attempt': attempt, 'value': step.value, 'time': time.time(), **extra})

    def _check(self) -> None:
        fault = self.rig.fault()
        if fault:
            raise TrippedError(f'a controller faulted: {fault}')

    def _step(self, index: int, total: int, step: Step, attempt: int) -> None:
        progress = Progress(index, total, step, attempt)
        self._progress(progress)
        c = step.configuration
        if step.kind == 'configure':
            self._announce(step, attempt, diameter=c.diameter, youngs_modulus=c.youngs_modulus,
                           grasp_force=c.grasp_force)
            self.rig.configure(c, self.rig_texts[c.name])
            self.rig.enable(GRASP)
            self.rig.enable(PUSH)
        elif step.kind == 'set_grasp':
            self._announce(step, attempt)
            self.rig.set_force(PUSH, 0.0)
            self.rig.set_force(GRASP, step.value)
        elif step.kind == 'wait_steady':
            self._announce(step, attempt)
            self._wait_steady(c, progress)
        elif step.kind == 'capture_reference':
            self.rig.capture_reference()
            self._announce(step, attempt)
        elif step.kind == 'set_external':
            self._announce(step, attempt)
            self.rig.set_force(PUSH, step.value)
        elif step.kind == 'hold':
            self._hold(step, attempt, progress)
        elif step.kind == 'release':
            self.rig.make_safe()
            self._announce(step, attempt)
        else:
            raise TrialError(f'unknown step {step.kind!r}')

    def _wait_steady(self, c: Configuration, progress: Progress) -> None:
        steady = self.protocol.steady
        start = self._clock()
        since: float | None = None
        while True:
            self._check()
            now = self._clock()
            force = self.rig.grasp_force()
            if force is not None and abs(force - c.grasp_force) <= steady.tolerance:
                since = now if since is None else since
                if now - since >= steady.time:
                    return
            else:
                since = None
            if now - start > steady.timeout:
                shown = 'no fresh sample' if force is None else f'{force:.2f} N'
                raise TrialError(
                    f'the grasp did not settle at {c.grasp_force:g} N +- {steady.tolerance:g} N '
                    f'for {steady.time:g} s within {steady.timeout:g} s (last: {shown})')
            progress.held = now - start
            self._progress(progress)
            self._sleep(POLL)

    def _hold(self, step: Step, attempt: int, progress: Progress) -> None:
        start = self._clock()
        recording = False
        while (held := self._clock() - start) < step.duration:
            self._check()
            if not recording and held >= step.duration - step.record:
                recording = True
                self._announce(Step('record', step.configuration, step.value), attempt)
            progress.held = held
            self._progress(progress)
            self._sleep(min(POLL, max(step.duration - held, 0.0)))
        self._check()
        self._announce(step, attempt, duration=step.duration, record=step.record)
