"""rosbag2 bags in MCAP storage, written through rosbags, that survive a killed recorder.

A bag is a directory holding ``metadata.yaml`` and one or more ``.mcap`` files, as
``ros2 bag record --storage mcap --max-bag-duration`` writes it. :class:`BagWriter` closes a
file (a *segment*) every ``segment_seconds`` and then rewrites ``metadata.yaml`` (atomically)
to list every closed file. Each segment is a whole bag written by rosbags' Writer in a hidden
directory and moved in when complete, so at every moment the bag directory is a readable bag:
a SIGKILL loses at most the segment being written (the last ``segment_seconds``), and SIGINT
or SIGTERM (through :meth:`BagWriter.close`) loses nothing.

Trial metadata goes into the bag's ``custom_data`` (metadata.yaml, version 9), where
``ros2 bag info`` and rosbags show it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
import os
from pathlib import Path
import shutil
import time
from typing import Any

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.typesys import Stores, get_typestore
import yaml

from softgrip_ros.errors import ConfigError, SoftgripError

BAG_VERSION = 9          # rosbag2's metadata version in Jazzy
METADATA = 'metadata.yaml'
QOS_OVERRIDES = 'qos_overrides.yaml'
# libyaml's C loader and dumper where PyYAML has them (metadata.yaml is rewritten per segment).
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_NEVER = QosTime(0x7FFFFFFF, 0xFFFFFFFF)   # rmw's "infinite" duration, as rosbag2 writes it
_DEFAULT = QosTime(0, 0)


def typestore() -> Any:
    """Return rosbags' Jazzy type store (message definitions for every standard type)."""
    return get_typestore(Stores.ROS2_JAZZY)


def offered_qos(reliable: bool, transient_local: bool) -> Qos:
    """Return the QoS a topic's publisher offered, in rosbags' terms, for playback."""
    return Qos(QosHistory.KEEP_LAST, 10,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               _NEVER, _NEVER, QosLiveliness.AUTOMATIC, _NEVER, False)


@dataclass(frozen=True)
class Topic:
    """A recorded topic: its name, message type and the QoS its publishers offered."""

    name: str
    msgtype: str
    qos: tuple[Qos, ...] = ()


class BagWriter:
    """Writes a segmented MCAP bag; see the module docstring.

    Not thread-safe: one thread writes (the recorder's).
    """

    def __init__(self, path: str | Path, *, segment_seconds: float = 2.0,
                 custom_data: dict[str, str] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise SoftgripError(f'bag {self.path} exists already: choose another output')
        if segment_seconds <= 0.0:
            raise SoftgripError(f'segment_seconds must be > 0, got {segment_seconds:g}')
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise SoftgripError(f'cannot make the bag directory {self.path}: '
                                f'{exc.strerror}') from None
        self.segment_seconds = segment_seconds
        self.custom_data = dict(custom_data or {})
        self._clock = clock
        self._store = typestore()
        self._topics: list[Topic] = []
        self._writer: Writer | None = None
        self._connections: list[Connection] = []
        self._segment = 0      # closed segments, and the next file's number
        self._next = 0         # the next hidden segment folder's number
        self._opened_at = 0.0
        self._files: list[dict[str, Any]] = []
        self._counts: dict[str, int] = {}
        self._closed = False
        self._write_metadata()

    @property
    def topics(self) -> tuple[Topic, ...]:
        """Return the topics added so far."""
        return tuple(self._topics)

    def known_type(self, msgtype: str) -> bool:
        """Return whether the type store knows a message type (else it cannot be recorded)."""
        return msgtype in self._store.fielddefs

    def add_topic(self, topic: Topic) -> int:
        """Add a topic; return the index :meth:`write` takes."""
        if not self.known_type(topic.msgtype):
            raise SoftgripError(f'cannot record {topic.name}: no definition of {topic.msgtype}')
        # Connected first: a topic rosbags refuses must not shift the indices of later ones.
        if self._writer is not None:
            self._connections.append(self._connect(self._writer, topic))
        self._topics.append(topic)
        self._counts.setdefault(topic.name, 0)
        return len(self._topics) - 1

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one trial metadata entry (written with the next closed segment)."""
        self.custom_data[key] = value

    def _connect(self, writer: Writer, topic: Topic) -> Connection:
        # No offered QoS in the bag: rosbags writes each channel's QoS through a YAML library
        # slow enough (0.1 s a segment) to stall recording at every segment, and it must be
        # the same in every file and metadata.yaml. The latched topics are listed instead in
        # qos_overrides.yaml, the file `ros2 bag play --qos-profile-overrides-path` takes.
        return writer.add_connection(topic.name, topic.msgtype, typestore=self._store)

    def _open_segment(self) -> None:
        # Numbers are never reused: a segment whose closing failed keeps its folder and data.
        folder = self.path / f'.segment-{self._next}'
        self._next += 1
        writer = Writer(folder, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._writer = writer
        self._connections = [self._connect(writer, t) for t in self._topics]
        self._opened_at = self._clock()

    def write(self, index: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message of topic ``index``, received at timestamp_ns."""
        if self._closed:
            raise SoftgripError(f'bag {self.path} is closed')
        if self._writer is None:
            self._open_segment()
        elif self._clock() - self._opened_at >= self.segment_seconds:
            self._close_segment()
            self._open_segment()
        self._writer.write(self._connections[index], timestamp_ns, data)
        self._counts[self._topics[index].name] += 1

    def roll_if_due(self) -> None:
        """Close the open segment if it is old enough: call it when no message arrives."""
        if self._writer is not None and self._clock() - self._opened_at >= self.segment_seconds:
            self._close_segment()

    def _close_segment(self) -> None:
        writer, self._writer = self._writer, None
        assert writer is not None
        writer.close()
        folder = writer.path
        name = f'{self.path.name}_{self._segment}.mcap'
        with open(Path(folder) / METADATA) as file:
            info = yaml.load(file, Loader=_LOADER)['rosbag2_bagfile_information']
        (folder / info['relative_file_paths'][0]).replace(self.path / name)
        shutil.rmtree(folder)
        entry = info['files'][0]
        entry['path'] = name
        entry['topics'] = {t['topic_metadata']['name']: t for t in
                           info['topics_with_message_count']}
        self._files.append(entry)
        self._segment += 1
        self._write_metadata()

    def _write_metadata(self) -> None:
        files = [{k: v for k, v in f.items() if k != 'topics'} for f in self._files]
        topics: dict[str, dict[str, Any]] = {}
        for f in self._files:
            for name, t in f['topics'].items():
                if name in topics:
                    topics[name]['message_count'] += t['message_count']
                else:
                    topics[name] = {'topic_metadata': dict(t['topic_metadata']),
                                    'message_count': t['message_count']}
        start = min((f['starting_time']['nanoseconds_since_epoch'] for f in files
                     if f['message_count']), default=0)
        end = max((f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
                   for f in files if f['message_count']), default=0)
        info = {
            'version': BAG_VERSION,
            'storage_identifier': 'mcap',
            'relative_file_paths': [f['path'] for f in files],
            'duration': {'nanoseconds': max(end - start, 0)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(f['message_count'] for f in files),
            'topics_with_message_count': list(topics.values()),
            'compression_format': '',
            'compression_mode': '',
            'files': files,
            'custom_data': dict(self.custom_data),
            'ros_distro': 'jazzy',
        }
        temporary = self.path / f'.{METADATA}.tmp'
        with open(temporary, 'w') as file:
            yaml.dump({'rosbag2_bagfile_information': info}, file, Dumper=_DUMPER,
                      sort_keys=False)
            file.flush()
            os.fsync(file.fileno())
        temporary.replace(self.path / METADATA)
        self._write_qos_overrides()

    def _write_qos_overrides(self) -> None:
        latched = {t.name: {'reliability': 'reliable', 'durability': 'transient_local',
                            'history': 'keep_last', 'depth': 1}
                   for t in self._topics
                   if any(q.durability == QosDurability.TRANSIENT_LOCAL for q in t.qos)}
        if latched:
            with open(self.path / QOS_OVERRIDES, 'w') as file:
                yaml.dump(latched, file, Dumper=_DUMPER, sort_keys=True)

    def close(self) -> None:
        """Close the open segment and write the final metadata.yaml; safe to call twice."""
        if self._closed:
            return
        if self._writer is not None:
            self._close_segment()
        else:
            self._write_metadata()
        self._closed = True

    def counts(self) -> dict[str, int]:
        """Return the messages written per topic so far (closed and open segments)."""
        return dict(self._counts)


def read_bag(path: str | Path,
             topics: Sequence[str] | None = None) -> Any:
    """Open a bag with rosbags for reading; raise SoftgripError (one line) if it cannot be."""
    bag = Path(path)
    if not (bag / METADATA).is_file():
        raise ConfigError(f'{bag} is not a rosbag2 bag (no {METADATA})')
    reader = Reader(bag)
    try:
        reader.open()
    except (ReaderError, OSError, KeyError, ValueError) as exc:
        raise ConfigError(f'cannot read the bag {bag}: {exc}') from None
    return reader


def bag_counts(path: str | Path) -> dict[str, tuple[str, int]]:
    """Return every topic of a bag with its type and message count, as rosbags reads it."""
    reader = read_bag(path)
    try:
        counts: dict[str, tuple[str, int]] = {}
        for c in reader.connections:
            _, count = counts.get(c.topic, (c.msgtype, 0))
            counts[c.topic] = (c.msgtype, count + c.msgcount)
        return counts
    finally:
        reader.close()


def bag_topics(path: str | Path) -> dict[str, tuple[str, int, float]]:
    """Return every topic's type, message count and rate (messages/s, first to last message).

    Reads every message's time (not its data): a few seconds for a trial's bag.
    """
    reader = read_bag(path)
    try:
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        count: dict[str, int] = {}
        kinds = {c.topic: c.msgtype for c in reader.connections}
        for connection, stamp, _ in reader.messages():
            topic = connection.topic
            first.setdefault(topic, stamp)
            last[topic] = stamp
            count[topic] = count.get(topic, 0) + 1
    finally:
        reader.close()
    out = {}
    for topic, kind in kinds.items():
        n = count.get(topic, 0)
        span = (last.get(topic, 0) - first.get(topic, 0)) * 1e-9
        out[topic] = (kind, n, (n - 1) / span if n > 1 and span > 0 else 0.0)
    return out
