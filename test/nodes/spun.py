"""A node under test spun beside a probe node that watches its diagnostics and calls it."""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import Trigger
from waiting import wait_for


class Spun:
    """A node under test and a probe node, spun together in a background executor.

    The probe collects /diagnostics; :meth:`status` finds the latest entry named
    ``status_name``, and :meth:`call` calls a std_srvs/Trigger service and waits for it.
    """

    def __init__(self, context, node, probe_name: str, status_name: str) -> None:
        self.node = node
        self.probe = rclpy.create_node(probe_name, context=context)
        self.status_name = status_name
        self.diagnostics: list[DiagnosticArray] = []
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                       50)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.probe)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def status(self):
        """Return the latest diagnostics entry of the node under test, or None."""
        for array in reversed(list(self.diagnostics)):
            for status in array.status:
                if status.name == self.status_name:
                    return status
        return None

    def value(self, key: str) -> str | None:
        """Return one value of the latest diagnostics entry, or None."""
        status = self.status()
        return None if status is None else {kv.key: kv.value for kv in status.values}.get(key)

    def call(self, service: str, timeout: float = 30.0) -> Trigger.Response:
        """Call a Trigger service and return its answer."""
        client = self.probe.create_client(Trigger, service)
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        assert wait_for(future.done, timeout)
        return future.result()

    def close(self) -> None:
        """Stop spinning and destroy both nodes (once; a second call does nothing)."""
        if getattr(self, '_closed', False):
            return
        self._closed = True
        self.executor.shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        self.probe.destroy_node()


def enable(probe, service: str, timeout: float = 30.0) -> list[str]:
    """Call a force controller's ~/enable until it succeeds; return every answer's message.

    A controller refuses until it has had a force sample, which on a busy machine can take a
    while after its load cell starts. Fails the test if it never succeeds.
    """
    from std_srvs.srv import SetBool

    client = probe.create_client(SetBool, service)
    assert client.wait_for_service(timeout_sec=timeout)
    answers: list[str] = []

    def enabled() -> bool:
        future = client.call_async(SetBool.Request(data=True))
        assert wait_for(future.done)
        answers.append(future.result().message)
        if not future.result().success:
            time.sleep(0.2)
        return future.result().success

    assert wait_for(enabled, timeout), answers
    return answers
