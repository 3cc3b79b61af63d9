"""A Python client of softgrip_sim, the simavr harness: start a firmware ELF, read its events.

Used by the firmware tests (test/firmware/) and the firmware benchmark (bench/bench_firmware.py).
The harness's command line, commands and event lines are described at the top of
softgrip_sim.c. Standard library only.
"""

from __future__ import annotations

from collections.abc import Callable
import os
from pathlib import Path
import subprocess
import threading
import time
from typing import NamedTuple

SIM = Path(__file__).resolve().parent / 'softgrip_sim'


def wait_for(predicate: Callable[[], object], timeout: float) -> bool:
    """Return whether ``predicate`` became true within ``timeout`` s (polled every 10 ms)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())


class Event(NamedTuple):
    """One line of the harness's output: its kind, simulated and wall time, the rest."""

    kind: str
    sim_ns: int
    wall_ns: int
    fields: tuple[str, ...]


class SimulatedBoard:
    """A firmware ELF running on softgrip_sim, with its events collected.

    ``options`` are the harness's (``--hx711 2,3,5``, ``--mpu6050 0x68``, ``--watch 9``...).
    :attr:`pty` is the board's serial port. :meth:`command` writes one harness command;
    :meth:`events` returns the events of a kind so far; :meth:`close` stops the harness and
    returns its final stats. ``priority`` > 0 runs the harness under SCHED_FIFO at that
    priority where permitted (else normally), as the fake rig runs its boards: a board keeps
    its own time, and the harness only paces itself to real time, so it sleeps when ahead.
    """

    def __init__(self, elf: Path, *options: str, priority: int = 0) -> None:
        def realtime() -> None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except (OSError, AttributeError):
                pass  # not permitted: normal scheduling, as the fake rig's fallback
        self.process = subprocess.Popen([str(SIM), *options, str(elf)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True, bufsize=1,
                                        preexec_fn=realtime if priority > 0 else None)
        self._events: list[Event] = []
        self._lock = threading.Lock()
        self.pty: str | None = None
        self.other_lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not wait_for(lambda: self.pty is not None and self.events('ready'), 20):
            self.close()
            raise RuntimeError(f'the harness did not start {elf.name}: {self.other_lines[-5:]}'
                                 f'{self.process.stderr.read() if self.process.stderr else ""}')

    def _read(self) -> None:
        for line in self.process.stdout:
            words = line.split()
            if not words:
                continue
            if words[0] == 'pty' and len(words) == 2:
                self.pty = words[1]
                continue
            try:
                event = Event(words[0], int(words[1]), int(words[2]), tuple(words[3:]))
            except (IndexError, ValueError):
                self.other_lines.append(line.rstrip())
                continue
            with self._lock:
                self._events.append(event)

    def events(self, kind: str) -> list[Event]:
        """Return the events of ``kind`` seen so far."""
        with self._lock:
            return [e for e in self._events if e.kind == kind]

    def command(self, line: str) -> None:
        """Send the harness one command line."""
        self.process.stdin.write(line + '\n')
        self.process.stdin.flush()

    def stats(self, timeout: float = 10.0) -> dict[str, float]:
        """Ask for a stats line and return its values by name."""
        before = len(self.events('stats'))
        self.command('stats')
        if not wait_for(lambda: len(self.events('stats')) > before, timeout):
            raise RuntimeError('the harness gave no stats line')
        return parse_stats(self.events('stats')[-1])

    def close(self) -> dict[str, float] | None:
        """Stop the harness; return its last stats (None if it gave none)."""
        if self.process.poll() is None:
            try:
                self.command('quit')
                self.process.wait(timeout=10)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait(timeout=5)
        self._reader.join(timeout=5)
        stats = self.events('stats')
        return parse_stats(stats[-1]) if stats else None


def parse_stats(event: Event) -> dict[str, float]:
    """Return a stats event's ``name=value`` fields as numbers."""
    values = {}
    for field in event.fields:
        name, _, value = field.partition('=')
        values[name] = float(value)
    return values


def pwm_events(board: SimulatedBoard, pin: int) -> list[tuple[int, float]]:
    """Return (simulated ns, duty) for each change of a watched PWM pin."""
    return [(e.sim_ns, float(e.fields[1])) for e in board.events('pwm') if e.fields[0] == str(pin)]
