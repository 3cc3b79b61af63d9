"""The shell's shared pieces: the sample handover, the diagnostics gate, the teardown guard."""

from __future__ import annotations

from softgrip_ros.devices.hx711 import SteadyCollector
from softgrip_ros.nodes._common import DiagnosticsGate, SampleHandover


def test_samples_go_to_the_current_collection_only():
    handover = SampleHandover()
    first = handover.begin(SteadyCollector(5))
    handover.offer(100)
    second = handover.begin(SteadyCollector(5))
    # The first request was superseded: woken, incomplete, and fed no more.
    assert first.done.is_set() and not first.collector.done
    for _ in range(5):
        handover.offer(200)
    assert second.done.is_set() and second.collector.mean() == (200.0, '')
    assert first.collector.mean()[0] is None
    assert not handover.active


def test_a_cancelled_collection_is_not_completed_later():
    handover = SampleHandover()
    gave_up = handover.begin(SteadyCollector(5))
    handover.cancel(gave_up)
    for _ in range(10):
        handover.offer(1)
    assert not gave_up.done.is_set() and not handover.active


def test_diagnostics_go_out_at_once_on_a_level_change_and_else_once_a_period():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    class Recorder:
        def __init__(self) -> None:
            self.sent: list[DiagnosticArray] = []

        def publish(self, message: DiagnosticArray) -> None:
            self.sent.append(message)

    now = [0.0]
    publisher = Recorder()
    gate = DiagnosticsGate(publisher, period=1.0, clock=lambda: now[0])

    def status(level: bytes, message: str = 'streaming') -> DiagnosticArray:
        return DiagnosticArray(status=[DiagnosticStatus(name='n', level=level, message=message)])

    assert gate.publish(status(DiagnosticStatus.OK))            # the first: out
    for t in (0.2, 0.4, 0.6, 0.8):
        now[0] = t
        assert not gate.publish(status(DiagnosticStatus.OK))    # the same: waits
    assert gate.publish(status(DiagnosticStatus.OK, 'a frame failed'))   # a new message: now
    now[0] = 0.9
    assert gate.publish(status(DiagnosticStatus.ERROR))         # a new level: at once
    now[0] = 1.1
    assert not gate.publish(status(DiagnosticStatus.ERROR))
    now[0] = 2.0
    assert gate.publish(status(DiagnosticStatus.ERROR))         # the period's beat
    assert [m.status[0].level for m in publisher.sent] == [
        DiagnosticStatus.OK, DiagnosticStatus.OK, DiagnosticStatus.ERROR, DiagnosticStatus.ERROR]


def test_a_gated_message_is_built_only_when_it_will_be_sent():
    sent: list[str] = []
    built: list[float] = []
    now = [0.0]

    class Publisher:
        def publish(self, message: str) -> None:
            sent.append(message)

    gate = DiagnosticsGate(Publisher(), period=1.0, clock=lambda: now[0])

    def build() -> str:
        built.append(now[0])
        return f'values at {now[0]}'
    levels = (('n', b'\x00', 'running'),)
    for t in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2):
        now[0] = t
        gate.publish_if_due(levels, build)
    assert built == [0.0, 1.0] and sent == ['values at 0.0', 'values at 1.0']
    now[0] = 1.3
    assert gate.publish_if_due((('n', b'\x02', 'fault: stale'),), build)   # a change: at once
    assert built[-1] == 1.3


TEARDOWN_CHILD = """
import os, signal, sys, time
from softgrip_ros.nodes._common import teardown_guard
with teardown_guard(float(sys.argv[1])):
    os.kill(os.getpid(), signal.SIGINT)   # ignored in the guard: no KeyboardInterrupt
    os.kill(os.getpid(), signal.SIGTERM)  # nor an end by SIGTERM
    time.sleep(float(sys.argv[2]))        # a teardown that takes this long
print('handlers', signal.getsignal(signal.SIGINT) is signal.default_int_handler,
      signal.getsignal(signal.SIGTERM) == signal.SIG_DFL, flush=True)
"""


def test_a_teardown_ignores_signals_and_gives_the_handlers_back():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, '-c', TEARDOWN_CHILD, '30', '0.3'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == 'handlers True True'


def test_a_teardown_that_hangs_dumps_its_stacks_and_exits_1():
    import subprocess
    import sys

    # A teardown that would take an hour (a middleware deadlock) ends at the bound instead.
    done = subprocess.run([sys.executable, '-c', TEARDOWN_CHILD, '0.5', '3600'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert 'Timeout (0:00:00.500000)!' in done.stderr and '<module>' in done.stderr, done.stderr
    assert 'handlers' not in done.stdout
