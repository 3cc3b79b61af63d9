"""The supervisor of `softgrip up`: restarts, the controllers that stay down, the stop order."""

from __future__ import annotations

from dataclasses import dataclass

from softgrip_ros.bringup.description import fake_suite
from softgrip_ros.bringup.processes import NodeProcess
from softgrip_ros.bringup.supervisor import Supervisor


@dataclass
class FakeProcess:
    """Stands in for a Popen: alive until given a return code."""

    pid: int
    returncode: int | None = None

    def poll(self) -> int | None:
        return self.returncode


class FakeSuite:
    """The Suite's interface, with processes that die when told."""

    def __init__(self, specs) -> None:
        self.specs = specs
        self.processes: dict[str, NodeProcess] = {}
        self.restarts: list[str] = []

    def __post_start__(self, name: str) -> None:
        """Hear of each node as it starts; a test replaces this to kill one at once."""

    def start(self, should_stop=None, started=None) -> bool:
        for i, spec in enumerate(self.specs):
            if should_stop is not None and should_stop():
                return False
            self.processes[spec.name] = NodeProcess(spec.name, [], f'/logs/{spec.name}.log',
                                                    spec, FakeProcess(100 + i))
            self.__post_start__(spec.name)
            started(spec.name)
        return True

    def dead(self) -> list[str]:
        return [n for n, e in self.processes.items() if e.process.returncode is not None]

    def restart(self, name: str) -> None:
        self.restarts.append(name)
        self.processes[name].process = FakeProcess(900 + len(self.restarts))

    def tail(self, name: str, lines: int = 5) -> str:
        return f'{name} said goodbye'

    def die(self, name: str, code: int = -9) -> None:
        self.processes[name].process.returncode = code

    def stop(self, on_stopped=None) -> dict[str, int | None]:
        codes = {}
        for name in ('grasp_force_controller', 'push_force_controller', 'fake_rig'):
            codes[name] = self.processes[name].process.returncode or 0
            on_stopped(name, codes[name])
        return codes


def make(clock, *, dies_at_start: str = '', stop_after: int = 0):
    suite = FakeSuite(fake_suite('/run'))
    if dies_at_start:
        suite.__post_start__ = lambda name: name == dies_at_start and suite.die(name, 1)
    said, shouted = [], []
    supervisor = Supervisor(suite, say=said.append, shout=shouted.append, clock=clock)
    asked = iter(range(10**6))
    supervisor.started = supervisor.start(
        (lambda: next(asked) >= stop_after) if stop_after else None)
    return suite, supervisor, said, shouted


def test_one_status_line_per_node_at_the_start():
    suite, _, said, _ = make(lambda: 0.0)
    assert [line.split()[:2] for line in said] == [[s.name, 'running'] for s in suite.specs]
    assert 'pid 100' in said[0] and '/logs/fake_rig.log' in said[0]


def test_a_node_dead_at_its_start_is_not_said_to_run_and_is_restarted_at_the_first_check():
    suite, supervisor, said, _ = make(lambda: 0.0, dies_at_start='imu_driver')
    assert supervisor.started is False
    assert 'imu_driver' not in [line.split()[0] for line in said]
    supervisor.check()
    assert suite.restarts == ['imu_driver']


def test_a_stop_asked_for_while_the_suite_starts_leaves_the_rest_unstarted():
    suite, supervisor, said, _ = make(lambda: 0.0, stop_after=3)
    assert supervisor.started is False
    assert list(suite.processes) == ['fake_rig', 'imu_driver', 'grasp_load_cell']
    assert 'grasp_force_controller' not in suite.processes


def test_a_dead_sensor_is_restarted_and_said_to_run_again():
    suite, supervisor, said, shouted = make(lambda: 0.0)
    suite.die('grasp_load_cell', 1)
    assert supervisor.check() == ['grasp_load_cell']
    assert suite.restarts == ['grasp_load_cell'] and not shouted
    assert said[-1].split()[:2] == ['grasp_load_cell', 'restarted'] and 'exit 1' in said[-1]
    assert supervisor.check() == []
    assert said[-1].split()[:2] == ['grasp_load_cell', 'running']


def test_a_node_that_keeps_dying_is_left_down_loudly():
    now = [0.0]
    suite, supervisor, said, shouted = make(lambda: now[0])
    for _ in range(3):
        suite.die('imu_driver')
        supervisor.check()
        now[0] += 5.0
    suite.die('imu_driver')
    supervisor.check()
    assert suite.restarts == ['imu_driver'] * 3
    assert said[-1].split()[:3] == ['imu_driver', 'given', 'up']
    assert 'died 4 times in 60 s and is left down' in shouted[-1]
    now[0] += 100.0    # given up is for good: no restart when the window has passed
    supervisor.check()
    assert suite.restarts == ['imu_driver'] * 3


def test_a_dead_controller_stays_down_and_is_named_again_later():
    now = [0.0]
    suite, supervisor, said, shouted = make(lambda: now[0])
    suite.die('push_force_controller')
    assert supervisor.check() == ['push_force_controller']
    assert suite.restarts == []
    assert 'PUSH_FORCE_CONTROLLER DIED (exit -9) and stays down' in shouted[-1]
    assert said[-1].split()[:2] == ['push_force_controller', 'down']
    now[0] += 10.0
    supervisor.check()
    assert len(shouted) == 1           # not every poll
    now[0] += 30.0
    supervisor.check()
    assert 'still DOWN' in shouted[-1] and suite.restarts == []


def test_the_stop_reports_each_exit_as_it_happens():
    suite, supervisor, said, _ = make(lambda: 0.0)
    codes = supervisor.stop()
    assert list(codes) == ['grasp_force_controller', 'push_force_controller', 'fake_rig']
    assert said[-4].startswith('stopping: the force controllers first')
    assert [line.split()[:2] for line in said[-3:]] == [[n, 'stopped'] for n in codes]
    assert all(line.endswith('exit 0') for line in said[-3:])
