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
"""

from __future__ import annotations

import gc
import os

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
