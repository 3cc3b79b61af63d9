"""The sensor nodes' shared shell: a failure while handling samples never ends the reader."""

from __future__ import annotations

from rclpy.parameter import Parameter

from softgrip_ros.devices.health import Level
from softgrip_ros.nodes.load_cell import LoadCellNode


def test_a_handler_that_raises_is_counted_said_and_survived(ros, tmp_path):
    node = LoadCellNode(context=ros, parameter_overrides=[
        Parameter('port', value=str(tmp_path / 'no_board'))])
    reports = []
    node.publish_health = lambda name, hw, level, text, values: reports.append((level, text))
    try:
        def broken(frames, arrival_ns):
            raise KeyError('a bug')
        handler = node.guarded(broken, 'load-cell frames')
        handler([], 0)          # raised inside: must not escape to the reader thread
        handler([], 0)
        assert node.internal_errors == 2
        node.check_health()
        node.check_health()     # said once, at the check after it happened
    finally:
        node.destroy_node()
    assert reports[0] == (Level.ERROR, "frame handling failed: KeyError: 'a bug'")
    assert reports[1][1] != reports[0][1]
