"""The segmented MCAP bag writer: readable by rosbags at every moment, complete on close."""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64, String
import yaml

from softgrip_ros.errors import SoftgripError
from softgrip_ros.trials.bag import BagWriter, Topic, bag_counts, offered_qos, read_bag

ROOT = Path(__file__).resolve().parents[2]


class Clock:
    """A settable clock for segment timing."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def write(writer: BagWriter, index: int, value: float, stamp: int) -> None:
    writer.write(index, stamp, serialize_message(Float64(data=value)))


def test_segments_close_on_time_and_the_bag_reads_back_in_order(tmp_path):
    clock = Clock()
    writer = BagWriter(tmp_path / 'bag', segment_seconds=1.0, clock=clock,
                       custom_data={'softgrip.protocol': 'p'})
    a = writer.add_topic(Topic('/a', 'std_msgs/msg/Float64', (offered_qos(True, False),)))
    for i in range(8):
        write(writer, a, float(i), 1_000 + i)
        clock.now += 0.3
    # A topic that appears later is in every later segment and in the metadata.
    b = writer.add_topic(Topic('/b', 'std_msgs/msg/String', (offered_qos(True, True),)))
    writer.write(b, 2_000, serialize_message(String(data='late')))
    writer.set_custom_data('softgrip.note', 'n')
    writer.close()
    writer.close()  # twice is harmless
    files = sorted(p.name for p in (tmp_path / 'bag').iterdir())
    assert files == ['bag_0.mcap', 'bag_1.mcap', 'bag_2.mcap', 'metadata.yaml',
                     'qos_overrides.yaml']
    # The latched topic is listed for `ros2 bag play --qos-profile-overrides-path`.
    overrides = yaml.safe_load((tmp_path / 'bag/qos_overrides.yaml').read_text())
    assert overrides == {'/b': {'reliability': 'reliable', 'durability': 'transient_local',
                                'history': 'keep_last', 'depth': 1}}
    info = yaml.safe_load((tmp_path / 'bag/metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap' and info['version'] == 9
    assert info['message_count'] == 9
    assert info['custom_data'] == {'softgrip.protocol': 'p', 'softgrip.note': 'n'}
    assert bag_counts(tmp_path / 'bag') == {'/a': ('std_msgs/msg/Float64', 8),
                                            '/b': ('std_msgs/msg/String', 1)}
    reader = read_bag(tmp_path / 'bag')
    values = [deserialize_message(raw, Float64).data
              for c, _, raw in reader.messages() if c.topic == '/a']
    reader.close()
    assert values == [float(i) for i in range(8)]


def test_an_unclosed_bag_is_readable_without_its_open_segment(tmp_path):
    clock = Clock()
    writer = BagWriter(tmp_path / 'bag', segment_seconds=1.0, clock=clock)
    a = writer.add_topic(Topic('/a', 'std_msgs/msg/Float64'))
    for i in range(10):
        write(writer, a, float(i), 1_000 + i)
        clock.now += 0.25
    # Not closed (as after SIGKILL): the closed segments are a bag; the open one is hidden.
    assert bag_counts(tmp_path / 'bag')['/a'][1] == 8
    assert (tmp_path / 'bag/.segment-2').is_dir()


@pytest.mark.system   # a child process
def test_a_killed_recorder_leaves_a_readable_bag(tmp_path):
    script = tmp_path / 'record.py'
    script.write_text(textwrap.dedent(f"""
        import time
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Float64
        from softgrip_ros.trials.bag import BagWriter, Topic
        w = BagWriter({str(tmp_path / 'bag')!r}, segment_seconds=0.2)
        a = w.add_topic(Topic('/a', 'std_msgs/msg/Float64'))
        i = 0
        while True:
            w.write(a, time.time_ns(), serialize_message(Float64(data=float(i))))
            i += 1
            if i == 200:
                print('going', flush=True)
            time.sleep(0.002)
    """))
    process = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == 'going'
    time.sleep(1.0)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    count = bag_counts(tmp_path / 'bag')['/a'][1]
    # About 1.4 s of writing at up to 500 a second; at most the open segment (0.2 s) is lost.
    assert count >= 200
    reader = read_bag(tmp_path / 'bag')
    values = [deserialize_message(raw, Float64).data for _, _, raw in reader.messages()]
    reader.close()
    assert values == [float(i) for i in range(len(values))] and len(values) == count


def test_mistakes_are_one_line_errors(tmp_path):
    (tmp_path / 'there').mkdir()
    with pytest.raises(SoftgripError, match='exists already'):
        BagWriter(tmp_path / 'there')
    with pytest.raises(SoftgripError, match='segment_seconds must be > 0'):
        BagWriter(tmp_path / 'b', segment_seconds=0.0)
    writer = BagWriter(tmp_path / 'c')
    with pytest.raises(SoftgripError, match='no definition of my_msgs/msg/Thing'):
        writer.add_topic(Topic('/t', 'my_msgs/msg/Thing'))
    writer.close()
    with pytest.raises(SoftgripError, match='is closed'):
        writer.write(0, 1, b'')
    with pytest.raises(SoftgripError, match='not a rosbag2 bag'):
        read_bag(tmp_path / 'there')
    (tmp_path / 'bad').mkdir()
    (tmp_path / 'bad/metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    with pytest.raises(SoftgripError, match='cannot read the bag'):
        read_bag(tmp_path / 'bad')


@pytest.mark.system   # an rclpy context, a node and a publisher
def test_a_recorder_stopped_at_once_still_records_a_latched_topic(tmp_path):
    # A trial refused at once publishes its latched events and stops within one discovery
    # period: the recorder's last look at stop() must find the topic and take its history.
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from softgrip_ros.nodes.recorder import DISCOVERY_PERIOD, TopicRecorder

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        writer = BagWriter(tmp_path / 'bag')
        recorder = TopicRecorder(context, writer, node_name='late_recorder')
        recorder.start()
        node = rclpy.create_node('late_publisher', context=context)
        latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publisher = node.create_publisher(String, '/late/events', latched)
        started = time.monotonic()
        for k in range(3):
            publisher.publish(String(data=f'event {k}'))
        recorder.stop()
        assert time.monotonic() - started < DISCOVERY_PERIOD + 1.0
        writer.close()
        node.destroy_node()
        assert bag_counts(tmp_path / 'bag').get('/late/events') == ('std_msgs/msg/String', 3)
    finally:
        rclpy.try_shutdown(context=context)
