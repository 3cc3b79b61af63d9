"""Real-time scheduling for a control thread, where the operating system allows it.

A 500 Hz loop that shares two cores with a fake rig, a recorder and five other nodes wakes
milliseconds late whenever every core is busy: the scheduler's fairness is not a deadline.
Under SCHED_FIFO the loop's thread preempts every normal thread when its timer fires, which
is what a control loop needs and what ros2_control-style drivers ask for. Linux grants it to
root, to CAP_SYS_NICE, or to users with an ``rtprio`` limit (``/etc/security/limits.conf``);
elsewhere the loop runs at normal priority and says so once. The loop sleeps between ticks;
were it ever to run away, the kernel's real-time throttling (``sched_rt_runtime_us``, 95 % by
default, -1 turns it off) still leaves other threads a share of each core, and the motor
driver's own command timeout zeroes the motor whenever commands stop.

No priority inside a virtual machine outlasts a virtual CPU that its host stops: the host's
"steal" (:class:`StealMeter`) is how a trip that came from such a stall says so.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
import gc
import os
import time

from softgrip_ros.control.force_pd import STALE_FAULT

try:
    import resource
except ImportError:  # not on every platform: then the limit is simply not named
    resource = None

#: SCHED_FIFO priorities a thread may ask for (1 lowest); 99 is left to the kernel's own.
PRIORITY_RANGE = (1, 98)


def use_fifo_priority(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority``; return '' or why not.

    0 asks for nothing (normal scheduling) and returns ''. Never raises for the operating
    system's refusal: a loop at normal priority is still a working loop.
    """
    if priority == 0:
        return ''
    low, high = PRIORITY_RANGE
    if not low <= priority <= high:
        return f'priority {priority} is outside {low}..{high}'
    if not hasattr(os, 'sched_setscheduler'):
        return 'this operating system has no SCHED_FIFO'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return f'not permitted ({_rtprio_hint(priority)})'
    except OSError as exc:
        return f'refused: {exc.strerror or exc}'
    return ''


def use_fifo_priority_for_process(priority: int) -> str:
    """Put this process's threads under SCHED_FIFO at ``priority`` or higher; '' or why not.

    For a process on a force path (a load-cell reader, the emulated boards, a force loop)
    whose other threads are light: a real-time thread that waits for the interpreter lock or
    for a middleware thread of its own process waits for that thread's turn on a busy core,
    unless that thread is real-time too. A thread already under SCHED_FIFO at a higher
    priority keeps it (a force loop stays above its own process's inputs). Threads started
    later inherit the policy of the thread that starts them. Linux only (/proc/self/task);
    elsewhere, the calling thread alone. 0 asks for nothing.
    """
    if priority == 0:
        return ''
    refused = use_fifo_priority(priority)
    if refused or not os.path.isdir('/proc/self/task'):
        return refused
    for tid in os.listdir('/proc/self/task'):
        try:
            thread = int(tid)
            if (os.sched_getscheduler(thread) == os.SCHED_FIFO
                    and os.sched_getparam(thread).sched_priority >= priority):
                continue
            os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except OSError as exc:
            return f'thread {tid} refused: {exc.strerror or exc}'
    return ''


def freeze_startup_objects() -> None:
    """Leave every object made so far out of the garbage collector's later full passes.

    A node's process holds some 50,000 objects once it is built (rclpy, numpy, the message
    classes). A full collection walks every one of them while it holds the interpreter lock,
    and no thread of the process runs meanwhile: 60 to 200 ms were measured on this project's
    2-core machine, longer than a force loop's stale timeout. Frozen, they are never walked
    again; later passes walk only what was made after (cyclic garbage among the frozen
    objects is never freed: there is none worth the pause).
    """
    gc.collect()
    gc.freeze()


def _rtprio_hint(priority: int) -> str:
    """Return what would permit ``priority``, naming this user's rtprio limit."""
    limit = None
    if resource is not None and hasattr(resource, 'RLIMIT_RTPRIO'):
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    have = '' if limit is None else f"; this user's rtprio limit is {limit}"
    return (f'needs root, CAP_SYS_NICE or an rtprio limit of at least {priority} in '
            f'/etc/security/limits.conf{have}')


def read_steal() -> list[float] | None:
    """Return each CPU's steal time so far (s), from /proc/stat; None where there is none.

    Steal is time a virtual CPU was ready to run but its host ran something else: for the
    programs inside, the machine stood still.
    """
    try:
        with open('/proc/stat') as stat:
            lines = []
            for line in stat:   # the cpu lines come first; the rest (interrupts) is long
                if not line.startswith('cpu'):
                    break
                lines.append(line.split())
        tick = os.sysconf('SC_CLK_TCK')
    except (OSError, ValueError, AttributeError):
        return None
    # 'cpu' is the sum; 'cpu0', 'cpu1', ... each one, whose 8th value is steal in ticks.
    per_cpu = [fields for fields in lines if fields[0] != 'cpu' and len(fields) > 8]
    try:
        return [int(fields[8]) / tick for fields in per_cpu] or None
    except ValueError:
        return None


class StealMeter:
    """How much time the host took from any one of this machine's CPUs lately; see the module.

    :meth:`sample` records each CPU's steal so far (call it a few times a second);
    :meth:`stolen` is the most any one CPU lost between the newest sample (taken now if
    ``refresh``) and the newest one at least ``window_s`` older: a span of ``window_s`` plus up
    to one sampling period. Where that older sample is over twice ``window_s`` old (the
    sampling thread was held up) the figure would cover far more than asked, and it is 0:
    unknown. Where the platform reports no steal (bare metal, not Linux) it is always 0.
    Samples from several threads are safe: a deque, read in time order.
    """

    def __init__(self, read: Callable[[], list[float] | None] = read_steal,
                 clock: Callable[[], float] = time.monotonic, keep: int = 64) -> None:
        self._read = read
        self._clock = clock
        self._samples: deque[tuple[float, list[float]]] = deque(maxlen=keep)
        self.at_fault = 0.0   # s of steal before the latest fault (:meth:`annotate`)

    def sample(self) -> None:
        """Record the steal so far."""
        steal = self._read()
        if steal is not None:
            self._samples.append((self._clock(), steal))

    def stolen(self, window_s: float, refresh: bool = True) -> float:
        """Return the most steal (s) of any one CPU over about the last ``window_s``."""
        if refresh:
            self.sample()
        samples = sorted(self._samples, key=lambda sample: sample[0])
        if len(samples) < 2:
            return 0.0
        newest_at, newest = samples[-1]
        older = [(at, steal) for at, steal in samples if at <= newest_at - window_s]
        if older and newest_at - older[-1][0] > 2.0 * window_s:
            return 0.0
        oldest = older[-1][1] if older else samples[0][1]
        return max((now - then for now, then in zip(newest, oldest)), default=0.0)

    def annotate(self, fault: str, stale_timeout_s: float, period_s: float) -> str:
        """Return a stale-data ``fault`` with the host's steal named, when that explains it.

        A stale trip in a virtual machine whose host just took a CPU says so: the data was as
        stale as the loop found it, and the trip was right, but no fix in the suite would have
        helped. The steal is over the stale timeout before the fault and up to two sampling
        periods ``period_s`` more; it is named from half the stale timeout on, which the
        host's ordinary steal (a few percent here) does not reach. Other faults, and '' (no
        fault), come back as they are. The steal is kept as :attr:`at_fault` (0 for those).
        """
        stale = fault.startswith(STALE_FAULT)
        self.at_fault = self.stolen(stale_timeout_s + period_s) if stale else 0.0
        return fault + steal_note(self.at_fault, stale_timeout_s / 2.0) if stale else fault

    def values(self) -> dict[str, int]:
        """Return, for diagnostics, the steal of the last second and at the latest fault (ms)."""
        return {'host_steal_ms': round(self.stolen(1.0, refresh=False) * 1e3),
                'fault_host_steal_ms': round(self.at_fault * 1e3)}


def steal_note(stolen_s: float, threshold_s: float = 0.01) -> str:
    """Return what a trip's message adds for ``stolen_s`` of host steal ('' below threshold)."""
    if stolen_s < threshold_s:
        return ''
    return (f'; meanwhile the host took {stolen_s * 1e3:.0f} ms from one of this virtual '
            "machine's CPUs (steal): likely the computer was held up, not the sensor")
