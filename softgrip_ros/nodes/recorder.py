"""Record every topic of the graph to a bag (trials/bag.py), as ``ros2 bag record -a`` would.

:class:`TopicRecorder` owns a node of its own and a thread. The thread looks for new topics
twice a second, subscribes to each with the QoS its publishers offer (best effort if any one
of them is; transient local if all are, so latched values are recorded too), and takes every
message as CDR bytes straight into the bag, stamped with the time it was received.

Why not an executor: rclpy's executor rebuilds its wait set and walks every handler for each
message. The suite publishes about 4,000 messages a second, and at that rate an executor
costs most of a core of this two-core machine. The recorder instead wakes every
``POLL_PERIOD`` and takes whatever every subscription holds (its depth covers the period many
times over): a recorder may be late by milliseconds, but must not be costly.

Standalone: ``ros2 run softgrip_ros recorder --ros-args -p output:=DIR`` records until SIGINT.
"""

from __future__ import annotations

import importlib
import threading
import time
from typing import Any

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from softgrip_ros.nodes._parameters import Declarer
from softgrip_ros.parameters import Param
from softgrip_ros.threads import name_os_thread
from softgrip_ros.trials.bag import BagWriter, Topic, offered_qos

#: Not recorded: parameter churn of every node says nothing about a trial.
EXCLUDED = ('/parameter_events',)
DISCOVERY_PERIOD = 0.5   # s
POLL_PERIOD = 0.05       # s: 50 ms of 1 kHz in a queue 2000 deep
#: s a stopping recorder waits for the history of latched topics it found only then.
LATE_HISTORY_WAIT = 0.5
#: Deep enough for a 1 kHz topic through a 2 s stall of this thread (a loaded machine, a
#: segment closing): a recorder must not drop what it is slow to take.
DEPTH = 2000


def message_class(type_name: str) -> Any:
    """Return the Python class of ``pkg/msg/Name``, or None if it is not installed."""
    try:
        package, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        return None


#: The `recorder` executable's parameters (the class takes its bag writer from its caller).
PARAMETERS = (
    Param('output', '', 'the bag folder to write (required)', read_only=True),
    Param('segment_seconds', 2.0, 's of messages per MCAP segment of the bag', 0.1, 3600.0,
          read_only=True),
)

class TopicRecorder:
    """Records the graph's topics into a :class:`BagWriter`; see the module docstring."""

    def __init__(self, context: Any, writer: BagWriter, node_name: str = 'softgrip_recorder',
                 excluded: tuple[str, ...] = EXCLUDED) -> None:
        self.writer = writer
        self.node = rclpy.create_node(node_name, context=context,
                                      use_global_arguments=False,
                                      enable_rosout=False, start_parameter_services=False)
        self._context = context
        self._excluded = set(excluded)
        self._subscriptions: list[tuple[Any, int]] = []   # (subscription, bag topic index)
        self._seen: set[str] = set()
        self.skipped: dict[str, str] = {}                 # topic -> why it is not recorded
        self.errors = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name='recorder', daemon=True)

    def start(self) -> None:
        """Subscribe to what is there now and start recording."""
        self._discover()
        self._thread.start()

    def _qos(self, topic: str) -> tuple[QoSProfile, bool, bool]:
        infos = self.node.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        profile = QoSProfile(
            depth=DEPTH,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                        else DurabilityPolicy.VOLATILE))
        return profile, reliable, latched

    def _discover(self) -> bool:
        added = False
        for name, types in self.node.get_topic_names_and_types():
            if name in self._seen or name in self._excluded:
                continue
            if not self.node.get_publishers_info_by_topic(name):
                continue  # only subscribers so far: its QoS is not known yet
            self._seen.add(name)
            if len(types) != 1:
                self.skipped[name] = f'{len(types)} types on one topic'
                continue
            cls = message_class(types[0])
            if cls is None or not self.writer.known_type(types[0]):
                self.skipped[name] = f'type {types[0]} unknown here'
                continue
            profile, reliable, latched = self._qos(name)
            index = self.writer.add_topic(Topic(name, types[0],
                                                (offered_qos(reliable, latched),)))
            subscription = self.node.create_subscription(cls, name, _ignore, profile, raw=True)
            self._subscriptions.append((subscription, index))
            added = True
        return added

    def _run(self) -> None:
        name_os_thread()
        # Not niced: a low-priority thread that needs the interpreter lock loses every race
        # for it against busy threads of this process, and was seen to record nothing for
        # 15 s, its subscriptions' queues overflowing meanwhile.
        next_discovery = time.monotonic() + DISCOVERY_PERIOD
        while not self._stop.is_set() and self._context.ok():
            try:
                if time.monotonic() >= next_discovery:
                    next_discovery = time.monotonic() + DISCOVERY_PERIOD
                    with self._lock:
                        self._discover()
                        self.writer.roll_if_due()
                self._stop.wait(POLL_PERIOD)
                with self._lock:
                    for subscription, index in self._subscriptions:
                        self._drain(subscription, index)
            except Exception:  # noqa: BLE001 - shutdown races; a recorder must not die mid-trial
                if self._stop.is_set() or not self._context.ok():
                    return
                self.errors += 1
                time.sleep(0.01)

    def _drain(self, subscription: Any, index: int) -> None:
        handle = subscription.handle
        for _ in range(DEPTH):
            taken = handle.take_message(subscription.msg_type, True)
            if taken is None:
                return
            data, info = taken
            stamp = info.get('received_timestamp') or time.time_ns()
            self.writer.write(index, stamp, data)

    def stop(self) -> None:
        """Take what is waiting, stop the thread and destroy the node (the bag stays open)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        with self._lock:
            # A last look for topics: a run shorter than DISCOVERY_PERIOD (a trial refused at
            # once) published its latched events before the thread ever saw the topic. A late
            # subscription still gets a latched topic's history, once matched.
            try:
                found = self._discover()
            except Exception:  # noqa: BLE001 - a context already shut down: nothing to find
                found = False
            until = time.monotonic() + (LATE_HISTORY_WAIT if found else 0.0)
            while True:
                for subscription, index in self._subscriptions:
                    try:
                        self._drain(subscription, index)
                    except Exception:  # noqa: BLE001 - a context already shut down
                        break
                if time.monotonic() >= until:
                    break
                time.sleep(POLL_PERIOD / 5)
        self.node.destroy_node()

    def counts(self) -> dict[str, int]:
        """Return the messages recorded per topic."""
        with self._lock:
            return self.writer.counts()


def _ignore(_message: Any) -> None:
    """Never called: the recorder takes messages itself."""


def main(args: list[str] | None = None) -> None:
    """Record every topic into the bag ``output`` until SIGINT (the `recorder` executable)."""
    import signal
    import sys

    from rclpy.signals import SignalHandlerOptions

    from softgrip_ros.errors import SoftgripError

    context = rclpy.Context()
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    params = rclpy.create_node('softgrip_recorder_params', context=context)
    try:
        values = Declarer(params).declare_all(PARAMETERS)
    except SoftgripError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown(context=context)
        raise SystemExit(1) from None
    finally:
        params.destroy_node()
    output, segment = values['output'], values['segment_seconds']
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        if not output:
            raise SoftgripError('set the bag folder: --ros-args -p output:=DIR')
        writer = BagWriter(output, segment_seconds=float(segment))
    except SoftgripError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown(context=context)
        raise SystemExit(1) from None
    recorder = TopicRecorder(context, writer)
    recorder.start()
    stop.wait()
    recorder.stop()
    writer.close()
    rclpy.try_shutdown(context=context)
    print(f'recorder: {sum(writer.counts().values())} messages on {len(writer.topics)} topics '
          f'in {output}')


if __name__ == '__main__':
    main()
