"""The base of the sensor drivers (the IMU, the load cells): what both shells do alike.

A driver reads its device in a thread of its own (devices/reader.StreamReader or
devices/poller.PollingReader) and publishes from that thread; its decisions live in the core
(devices/imu_pipeline.py, devices/load_cell_pipeline.py, devices/health.py). What is left for
the shell, and the same for both, is here:

* the link-state log lines (:meth:`SensorNode.log_link_state`);
* the guarded sample handler: a bug in handling one batch is counted, said (throttled) and
  shown in diagnostics, and never ends the reader thread (:meth:`SensorNode.guarded`);
* the reader's health facts and the /diagnostics status built from a level and message
  (:meth:`SensorNode.reader_facts`, :meth:`SensorNode.publish_health`), with the rate
  measured over whole windows;
* the latched calibration topic (:meth:`SensorNode.publish_calibration`);
* the teardown: reader stopped and joined, link closed, then the node (:meth:`destroy_node`).
"""

from __future__ import annotations

from collections.abc import Callable
import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from std_msgs.msg import String

from softgrip_ros import conversions
from softgrip_ros.devices.health import Level, RateWindow, ReaderFacts
from softgrip_ros.devices.link import DeviceLink, LinkState
from softgrip_ros.nodes._common import DIAGNOSTICS_CHECK, LATCHED, RATE_WINDOW, DiagnosticsGate


class SensorNode(Node):
    """A device driver node: parameters in ``self._p``, a reader, a link; see the module doc.

    A subclass sets ``self.link`` and ``self.reader`` (with ``start``, ``stop``, ``running``
    and ``error``), calls :meth:`start_sensor` once its topics exist, and implements
    :meth:`check_health`.
    """

    #: Shown in the log lines: 'IMU', 'load cell'.
    device_name = 'device'

    @property
    def process_priority(self) -> int:
        """SCHED_FIFO priority for this node's whole process under run_node."""
        return self._p['priority']

    def start_sensor(self, calibration_topic: str) -> None:
        """Make the shared publishers and the health timer; the subclass starts its reader."""
        self.stopping = threading.Event()
        self.internal_errors = 0
        self._internal_reported = 0
        self._last_internal_error = ''
        self.rates = RateWindow(RATE_WINDOW)
        self._calibration_pub = self.create_publisher(String, calibration_topic, LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))
        self.create_timer(DIAGNOSTICS_CHECK, self.check_health)

    def check_health(self) -> None:
        """Publish this driver's /diagnostics status (a subclass's own)."""
        raise NotImplementedError

    @property
    def published(self) -> int:
        """Return the samples published so far."""
        return self.pipeline.published

    def publish_calibration(self, calibration: Any) -> None:
        """Publish the calibration in use, as its file's YAML, latched."""
        self._calibration_pub.publish(String(data=calibration.to_yaml()))

    def log_link_state(self, state: LinkState, where: str,
                       on_connected: Callable[[], None] = lambda: None) -> None:
        """Say a link change (quiet while stopping); run ``on_connected`` on a reconnection."""
        if self.stopping.is_set():
            return  # closing on shutdown: nothing to report
        if state is LinkState.CONNECTED:
            self.get_logger().info(f'{self.device_name} connected: {where}')
            on_connected()
        else:
            self.get_logger().warning(
                f'{self.device_name} disconnected: {self.link.stats.last_error}; retrying '
                'with backoff', throttle_duration_sec=5.0)

    def guarded(self, handle: Callable[..., None], what: str) -> Callable[..., None]:
        """Return ``handle`` for the reader thread, failing safely (see the module doc)."""
        def run(*args: Any) -> None:
            try:
                handle(*args)
            except Exception as exc:  # noqa: BLE001 - reported, and the thread lives on
                if not self.context.ok():
                    return  # shutting down (SIGINT took the context first): nothing to say
                self.internal_errors += 1
                self._last_internal_error = f'{type(exc).__name__}: {exc}'
                self.get_logger().error(f'handling {what} failed: '
                                        f'{self._last_internal_error}',
                                        throttle_duration_sec=5.0)
        return run

    def reader_facts(self, last_sample: float | None, now: float) -> ReaderFacts:
        """Return the reader's facts at this check, and count its internal errors as said."""
        failure = ''
        reader = self.reader
        if not self.stopping.is_set():
            if reader.error is not None:
                failure = f'the {self.reader_kind} stopped: {reader.error!r}'
            elif not reader.running:
                failure = f'the {self.reader_kind} is not running'
        internal = (self._last_internal_error
                    if self.internal_errors > self._internal_reported else '')
        self._internal_reported = self.internal_errors
        down = self.link.state is LinkState.DISCONNECTED
        return ReaderFacts(failure, internal, self.link.stats.last_error if down else None,
                           None if last_sample is None else now - last_sample,
                           self._p['stale_timeout'])

    @property
    def reader_kind(self) -> str:
        """Return what the reader is called in diagnostics."""
        return 'serial reader'

    def publish_health(self, name: str, hardware_id: str, level: Level, message: str,
                       values: dict[str, object]) -> None:
        """Publish one /diagnostics status (sent at once on a change, else at 1 Hz)."""
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(name, hardware_id, bytes([level]),
                                                        message, values))
        self._diagnostics_pub.publish(msg)

    def measured_rate(self, published: int) -> float:
        """Return the published rate over the last whole window."""
        return self.rates.update(published)

    def destroy_node(self) -> None:
        """Stop and join the reader thread, release the device, then destroy the node."""
        self.stopping.set()
        self.reader.stop()
        link: DeviceLink = self.link
        link.close()
        super().destroy_node()

