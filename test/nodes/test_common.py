"""The shell's shared pieces: the sample handover, the diagnostics gate, the teardown guard."""

from __future__ import annotations

import time

import pytest

from softgrip_ros.devices.handover import SampleHandover
from softgrip_ros.devices.hx711 import SteadyCollector
from softgrip_ros.nodes._common import DiagnosticsGate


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
import signal, sys, time
# After a stop signal, run_node leaves both signals ignored: the process is ending.
found = (signal.SIG_IGN, signal.SIG_IGN)
import rclpy.node
from softgrip_ros.nodes import _common

class SlowToStop(rclpy.node.Node):
    def __init__(self):
        super().__init__('slow_to_stop')
        # 'up' once it spins: a signal sent on 'up' then never lands inside the constructor.
        self._up = self.create_timer(0.01, self._say_up)

    def _say_up(self):
        self._up.cancel()
        print('up', flush=True)

    def destroy_node(self):
        print('tearing down', flush=True)
        time.sleep(float(sys.argv[2]))
        print('destroyed', flush=True)
        super().destroy_node()

_common.TEARDOWN_BOUND_S = float(sys.argv[1])
_common.run_node('slow', SlowToStop)
print('handlers', signal.getsignal(signal.SIGINT) == found[0],
      signal.getsignal(signal.SIGTERM) == found[1], flush=True)
print('found', found, 'now', signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM),
      flush=True)
time.sleep(float(sys.argv[1]) + 0.5)  # a watchdog left armed would end the process here
"""


def _start_and_interrupt(bound_s: float, teardown_s: float):
    import signal
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, '-c', TEARDOWN_CHILD, str(bound_s),
                              str(teardown_s)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    lines = []
    for wanted in ('up', 'tearing down'):
        while (line := child.stdout.readline().strip()) != wanted:
            assert line or child.poll() is None, (lines, child.stderr.read())
            lines.append(line)
        lines.append(line)
        if wanted == 'up':
            child.send_signal(signal.SIGINT)
    # The impatient user: more signals while the node tears down.
    child.send_signal(signal.SIGINT)
    child.send_signal(signal.SIGTERM)
    out, err = child.communicate(timeout=60)
    return child.returncode, '\n'.join(lines) + '\n' + out, err


def test_signals_during_a_teardown_are_ignored_and_stay_ignored_to_the_exit():
    code, out, err = _start_and_interrupt(bound_s=5.0, teardown_s=1.0)
    assert code == 0, (out, err)
    assert 'destroyed' in out and 'handlers True True' in out, (out, err)


@pytest.mark.parametrize('gap_s', [0.0, 0.02, 0.05, 0.1, 0.2])
def test_a_second_sigint_on_the_way_out_leaves_the_exit_status_0(gap_s):
    # `ros2 launch` in a terminal, Ctrl-C: the terminal's SIGINT reaches every node, then
    # launch sends each its own. The second one once ended the node by SIGINT (exit -2).
    import signal
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, '-c', TEARDOWN_CHILD, '1.0', '0.0'],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == 'up'
    child.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    assert child.returncode == 0, (out, err)


def test_a_teardown_that_hangs_dumps_its_stacks_and_exits_1():
    # A teardown that would take an hour (a middleware deadlock) ends at the bound instead.
    code, out, err = _start_and_interrupt(bound_s=1.0, teardown_s=3600.0)
    assert code == 1, (out, err)
    assert 'Timeout (0:00:01)!' in err and 'destroy_node' in err, err
    assert 'destroyed' not in out


def _spin_with_a_failing_timer(shut_down_first: bool) -> None:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import String

    from softgrip_ros.nodes._common import release_executor, spin_until

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('spin_until_probe', context=context)
    publisher = node.create_publisher(String, '~/late', 10)

    def tick() -> None:
        if shut_down_first:
            context.shutdown()  # as rclpy's signal handler does, from its own thread
            publisher.publish(String(data='after the shutdown'))
        else:
            raise RuntimeError('a bug in a callback')
    node.create_timer(0.01, tick)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    try:
        spin_until(executor, context)
    finally:
        release_executor(executor, node)
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_callback_failing_because_the_context_shut_down_ends_the_spin_quietly():
    import pytest

    _spin_with_a_failing_timer(shut_down_first=True)  # returns: the shutdown asked for
    with pytest.raises(RuntimeError, match='a bug'):
        _spin_with_a_failing_timer(shut_down_first=False)


def test_unless_shut_down_passes_errors_on_while_the_context_is_up():
    import pytest
    import rclpy

    from softgrip_ros.nodes._common import unless_shut_down

    context = rclpy.Context()
    rclpy.init(context=context)
    with pytest.raises(RuntimeError, match='up'), unless_shut_down(context):
        raise RuntimeError('context still up')
    context.shutdown()
    with unless_shut_down(context):
        raise RuntimeError('publisher context is invalid')
