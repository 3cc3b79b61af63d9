"""``softgrip up``: the suite in the foreground, supervised.

The :class:`Supervisor` starts the suite's processes
(:class:`~softgrip_ros.bringup.processes.Suite`) in a session of their own, so that the
terminal's Ctrl-C reaches it alone, and then:

- prints one status line per node whenever that node's state changes;
- restarts a node that dies, at most :data:`RESTART_LIMIT` times in :data:`RESTART_WINDOW_S`,
  except a force controller: a controller that dies stays down, loudly, because a motor is
  involved (its driver board has already zeroed the motor when the commands stopped);
- on :meth:`stop` (Ctrl-C) stops the nodes one at a time, controllers first: each zeroes its
  motor while its load cell still reads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import time

from softgrip_ros.bringup.processes import Suite

#: A node that dies this often within the window is left down (its log says why).
RESTART_LIMIT = 3
RESTART_WINDOW_S = 60.0
#: How often a controller that is down is named again.
REMIND_EVERY_S = 30.0


@dataclass
class _Watch:
    """What the supervisor knows of one node."""

    state: str = 'starting'
    restarts: list[float] = field(default_factory=list)
    reminded: float = 0.0


class Supervisor:
    """Starts and watches a suite; see the module docstring.

    ``say`` takes a status line (stdout), ``shout`` a line that must be seen (stderr).
    """

    def __init__(self, suite: Suite, *, say: Callable[[str], None],
                 shout: Callable[[str], None], clock: Callable[[], float] = time.monotonic,
                 restart_limit: int = RESTART_LIMIT,
                 restart_window: float = RESTART_WINDOW_S) -> None:
        self.suite = suite
        self.say = say
        self.shout = shout
        self.clock = clock
        self.restart_limit = restart_limit
        self.restart_window = restart_window
        self.watch = {spec.name: _Watch() for spec in suite.specs}

    def _status(self, name: str, state: str, detail: str = '') -> None:
        self.watch[name].state = state
        entry = self.suite.processes.get(name)
        pid = entry.process.pid if entry and entry.process else '-'
        line = f'{name:<24} {state:<10} pid {pid!s:<8}'
        self.say((line + (f' {detail}' if detail else '')).rstrip())

    def start(self, should_stop: Callable[[], bool] | None = None) -> bool:
        """Start every node in the suite's order, a status line for each as it starts.

        A node that is already gone is not said to run: the next :meth:`check` handles it.
        Returns whether every node started and runs.
        """
        def started(name: str) -> None:
            entry = self.suite.processes[name]
            if entry.running():
                self._status(name, 'running', f'log {entry.log}')
        complete = self.suite.start(should_stop=should_stop, started=started)
        return complete and not self.suite.dead()

    def check(self) -> list[str]:
        """Look at every node once; restart what may be restarted; return the nodes down."""
        now = self.clock()
        down = []
        for spec in self.suite.specs:
            entry = self.suite.processes.get(spec.name)
            watch = self.watch[spec.name]
            if entry is None or entry.running():
                if watch.state == 'restarted' and entry is not None:
                    self._status(spec.name, 'running')
                continue
            code = entry.process.returncode if entry.process else None
            down.append(spec.name)
            if watch.state in ('down', 'given up'):
                if now - watch.reminded >= REMIND_EVERY_S and spec.drives_a_motor:
                    watch.reminded = now
                    self.shout(f'softgrip up: {spec.name} is still DOWN (it drives a motor and '
                               'is never restarted on its own): Ctrl-C, find the cause in its '
                               'log, then start the suite again')
                continue
            last = self.suite.tail(spec.name, 3)
            if spec.drives_a_motor:
                watch.reminded = now
                self._status(spec.name, 'down', f'exit {code}')
                self.shout(f'softgrip up: {spec.name.upper()} DIED (exit {code}) and stays '
                           'down: it drives a motor, so it is never restarted on its own; its '
                           'driver board zeroes the motor when commands stop. Last log: '
                           f'{last or "(empty)"}')
                continue
            watch.restarts = [t for t in watch.restarts if now - t < self.restart_window]
            if len(watch.restarts) >= self.restart_limit:
                self._status(spec.name, 'given up', f'exit {code}')
                self.shout(f'softgrip up: {spec.name} died {len(watch.restarts) + 1} times in '
                           f'{self.restart_window:.0f} s and is left down: {last or "(empty)"}')
                continue
            watch.restarts.append(now)
            self.suite.restart(spec.name)
            self._status(spec.name, 'restarted', f'exit {code}, restart {len(watch.restarts)}: '
                         f'{last or "(empty log)"}')
        return down

    def stop(self) -> dict[str, int | None]:
        """Stop every node, controllers first; a status line each; return the exit codes."""
        self.say('stopping: the force controllers first, each zeroing its motor')

        def stopped(name: str, code: int | None) -> None:
            self._status(name, 'stopped', f'exit {code}' if code is not None
                         else 'did not stop in time: killed')
        return self.suite.stop(on_stopped=stopped)
