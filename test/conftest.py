"""Test-wide set-up: ROS isolation, the unit/system split, and the guard on unit runs.

Isolation: discovery stays on this machine and each run claims its own domain. Both variables
are set at import time, before any test module imports rclpy, and are inherited by every
process a test starts (nodes, the colcon-built executables).

The split (``make unit`` is ``pytest -m "not system"``, ``make system`` is ``-m system``,
``make test`` runs both): a test is a *system* test when it starts a ROS graph, a child
process, a browser or the fake rig's nodes, and a *unit* test otherwise. The marker is given
here, not in each test: every test under a directory of :data:`SYSTEM_DIRECTORIES`, in a
module of :data:`SYSTEM_MODULES` or using a fixture of :data:`SYSTEM_FIXTURES` is a system
test. A single such test in a module of unit tests carries ``@pytest.mark.system`` itself.
When a run holds unit tests only, a unit test that initialises rclpy, builds a node or starts
a process fails, naming what it did: a missing marker cannot hide in the developer's loop.

Helpers shared between tests live in the package ``test/support/`` (``from support.waiting
import wait_for``); ``pythonpath`` in setup.cfg puts ``test/`` on the path for that.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import fcntl
import functools
import os
from pathlib import Path
import subprocess
import tempfile

from hypothesis import settings
import pytest

DOMAIN_RANGE = range(20, 101)
_lock_handle = None


def claim_domain_id() -> int:
    """Claim a ROS domain id no other test run on this machine holds, by a held file lock."""
    global _lock_handle
    lock_dir = Path(tempfile.gettempdir()) / 'softgrip_ros-test-domains'
    lock_dir.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_RANGE)
    for offset in range(len(DOMAIN_RANGE)):
        domain = DOMAIN_RANGE[(start + offset) % len(DOMAIN_RANGE)]
        handle = open(lock_dir / f'{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _lock_handle = handle  # held until this process exits
        return domain
    raise RuntimeError('every ROS domain id in 20..100 is held by another test run')


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'SOFTGRIP_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['SOFTGRIP_TEST_DOMAIN_ID']
else:
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())

# No per-example deadline: that would be a wall-clock assertion on a shared, noisy machine.
# CI runs a fixed set of examples so that a red run can be reproduced; locally they vary.
settings.register_profile('default', deadline=None)
settings.register_profile('ci', deadline=None, derandomize=True, print_blob=True)
settings.load_profile('ci' if os.environ.get('CI') else 'default')


#: Directories under test/ whose every test is a system test: the node tests build nodes and
#: contexts, or start the suite's processes; the firmware and two-computer tests start them.
SYSTEM_DIRECTORIES = ('nodes', 'firmware', 'deployment')
#: Modules elsewhere whose every test is a system test: a colcon build with `ros2 run`'s
#: steps, and the venv bootstrap run through sh and make.
SYSTEM_MODULES = ('test_ros2_run.py', 'test_bootstrap.py')
#: Fixtures that give a test a ROS context (test/nodes/conftest.py).
SYSTEM_FIXTURES = ('ros',)
TEST_ROOT = Path(__file__).resolve().parent


def is_system(item: pytest.Item) -> bool:
    """Return whether ``item`` is a system test by the rules above or its own marker."""
    if item.get_closest_marker('system') is not None:
        return True
    path = Path(item.path).resolve()
    try:
        parts = path.relative_to(TEST_ROOT).parts
    except ValueError:   # a test file given from outside test/: only its marker counts
        parts = ()
    return (any(part in SYSTEM_DIRECTORIES for part in parts[:-1])
            or path.name in SYSTEM_MODULES
            or any(name in SYSTEM_FIXTURES for name in getattr(item, 'fixturenames', ())))


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark the system tests before ``-m`` deselects (tryfirst: before the mark plugin)."""
    for item in items:
        if item.get_closest_marker('system') is None and is_system(item):
            item.add_marker(pytest.mark.system)


class UnitRunGuard:
    """While only unit tests run, record any rclpy context, node or process one starts.

    The patched calls raise as well, but code under test may catch that (a command line
    prints one line for any error), so the record is what fails the test: its report is
    turned into a failure after the fact, in :func:`pytest_runtest_makereport`.
    """

    def __init__(self) -> None:
        self.current: str | None = None
        self.seen: dict[str, list[str]] = {}
        self._undo: list[Callable[[], None]] = []

    def install(self) -> None:
        """Wrap the calls that start processes, rclpy contexts and nodes."""
        self._wrap(subprocess.Popen, '_execute_child', 'started a process')
        for name in ('fork', 'posix_spawn', 'posix_spawnp', 'system'):
            self._wrap(os, name, f'called os.{name}')
        try:
            import rclpy.context
            import rclpy.node
        except ImportError:   # no ROS here: nothing of it can start
            return
        self._wrap(rclpy.context.Context, 'init', 'initialised an rclpy context')
        self._wrap(rclpy.node.Node, '__init__', 'built an rclpy node')

    def uninstall(self) -> None:
        """Put the wrapped calls back."""
        while self._undo:
            self._undo.pop()()

    def _wrap(self, owner: object, name: str, what: str) -> None:
        original = getattr(owner, name, None)
        if original is None:
            return

        @functools.wraps(original)
        def guarded(*args: object, **kwargs: object) -> object:
            if self.current is not None:
                self.seen.setdefault(self.current, []).append(what)
                raise RuntimeError(f'a unit test {what}: mark it system (see test/conftest.py)')
            return original(*args, **kwargs)

        setattr(owner, name, guarded)
        self._undo.append(lambda: setattr(owner, name, original))


_guard: UnitRunGuard | None = None


def pytest_collection_finish(session: pytest.Session) -> None:
    """Guard the run when, after ``-m`` and any other selection, it holds no system test."""
    global _guard
    if session.items and not any(is_system(item) for item in session.items):
        _guard = UnitRunGuard()
        _guard.install()


def pytest_unconfigure() -> None:
    """Put the wrapped calls back once the run is over."""
    global _guard
    if _guard is not None:
        _guard.uninstall()
        _guard = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item) -> Iterator[None]:
    """Tell the guard which test is running (setup, call and teardown alike)."""
    if _guard is not None:
        _guard.current = item.nodeid
    try:
        return (yield)
    finally:
        if _guard is not None:
            _guard.current = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item) -> Iterator[pytest.TestReport]:
    """Fail a unit test that the guard caught, even where the code under test hid the error."""
    report = yield
    if _guard is not None and item.nodeid in _guard.seen:
        what = ', '.join(sorted(set(_guard.seen.pop(item.nodeid))))
        report.outcome = 'failed'
        report.longrepr = (f'{item.nodeid} is a unit test but {what}: a test that starts a '
                           'ROS graph or a process is a system test (test/conftest.py)')
    return report
