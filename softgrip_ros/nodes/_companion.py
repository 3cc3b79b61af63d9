"""What a node runs beside the executor run_node would give it: its own, and inputs it takes.

:class:`ExecutorThread` is a node's own EventsExecutor, spun on a thread of the node's own.
Why a node wants one: its callbacks then run on a thread it controls, at a priority it chooses,
and the same way wherever it is built (under ``ros2 run``, in a test, in a process of several
nodes): whoever hosts it only waits. The force controller's events thread is one, one SCHED_FIFO
priority below its loop; the node marks itself ``spun_by_own_thread`` so that run_node (and the
tests' Spun) leave it to that thread. The spin is bounded (``spin_until``: rclpy 7.1's
EventsExecutor busy-waits on an unbounded one), and on teardown the node is released from the
executor before it is destroyed (``release_executor`` says why).

:func:`hand_taken_subscription` is a subscription whose messages its node takes itself, with
``take_message``, in batches or in a thread of its own, instead of one executor dispatch each;
:class:`WaitedInputs` lets such a thread wait for them (the force loop waits on its force
samples and e-stop so that no other callback can hold one back).
"""

from __future__ import annotations

from collections.abc import Callable
import threading
from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

from softgrip_ros.control.realtime import use_fifo_priority
from softgrip_ros.nodes._common import release_executor, spin_until
from softgrip_ros.threads import name_os_thread


class ExecutorThread(threading.Thread):
    """A node's own EventsExecutor, spun on this thread until ``stop`` is set; see the module.

    ``priority`` is the SCHED_FIFO priority the thread asks for (0: none; a refusal is left to
    the node to report). ``on_failure`` gets an exception a callback let out of the spin while
    the node still runs (one during the shutdown is the shutdown); without it the thread
    ends with the exception.
    """

    def __init__(self, node: Node, name: str, stop: threading.Event, *, priority: int = 0,
                 on_failure: Callable[[Exception], None] | None = None) -> None:
        super().__init__(name=name, daemon=True)
        self.node = node
        self.stop = stop
        self.priority = priority
        self.on_failure = on_failure
        self.executor = EventsExecutor(context=node.context)
        self.executor.add_node(node)

    def run(self) -> None:
        """Spin the node until ``stop`` is set or its context shuts down."""
        name_os_thread()
        use_fifo_priority(self.priority)
        try:
            spin_until(self.executor, self.node.context, self.stop)
        except Exception as exc:
            if not self.node.context.ok() or self.stop.is_set():
                return
            if self.on_failure is None:
                raise
            self.on_failure(exc)

    def close(self, timeout: float = 2.0) -> None:
        """Stop the spin, join the thread and release the node; call before destroying it."""
        self.stop.set()
        self.executor.wake()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=timeout)
        release_executor(self.executor, self.node)


def hand_taken_subscription(node: Node, msg_type: Any, topic: str, qos: Any,
                            raw: bool = False) -> Subscription:
    """Create a subscription no executor takes from: ``node`` takes its messages itself.

    It is the node's own (``ros2 node info`` shows it), but out of rclpy's list that executors
    take work from, so no callback is ever run for it, and the node's ``destroy_node`` does not
    destroy it: destroy it there by hand (:meth:`WaitedInputs.destroy` does). Without rclpy's
    default QoS-event handlers: what they would log, the node reports in its own way.
    """
    subscription = node.create_subscription(
        msg_type, topic, _taken_by_hand, qos, raw=raw,
        event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
    node._subscriptions.remove(subscription)
    return subscription


class WaitedInputs:
    """Hand-taken subscriptions one thread waits on, and a guard condition that wakes it sooner.

    Only that thread calls :meth:`wait`; it then takes the messages itself
    (``subscription.handle.take_message``). Any thread may :meth:`wake` it.
    """

    def __init__(self, node: Node, *subscriptions: Subscription) -> None:
        self.subscriptions = subscriptions
        self._context = node.context
        self._guard = _rclpy.GuardCondition(node.context.handle)
        self._wait_set: Any = None

    def wake(self) -> None:
        """End the current (or the next) wait at once."""
        self._guard.trigger_guard_condition()

    def wait(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for a message on any of the subscriptions, or a wake."""
        if self._wait_set is None:  # made in the waiting thread, on its first wait
            self._wait_set = _rclpy.WaitSet(len(self.subscriptions), 1, 0, 0, 0, 0,
                                            self._context.handle)
        wait_set = self._wait_set
        wait_set.clear_entities()
        for subscription in self.subscriptions:
            wait_set.add_subscription(subscription.handle)
        wait_set.add_guard_condition(self._guard)
        wait_set.wait(max(round(timeout_s * 1e9), 0))

    def destroy(self) -> None:
        """Destroy the subscriptions and the guard; call once the waiting thread has ended."""
        self._wait_set = None  # it holds the subscriptions' handles
        for subscription in self.subscriptions:
            subscription.destroy()
        self._guard.destroy_when_not_in_use()


def _taken_by_hand(_message: object) -> None:
    """Never called: no executor takes these subscriptions' messages."""
