"""`ros2 run softgrip_ros load_cell`: one HX711 load cell, read from its microcontroller.

One instance per cell, each with its own name and calibration file:
``ros2 run softgrip_ros load_cell --ros-args -r __node:=grasp_load_cell --params-file
config/load_cells.yaml``. Publishes ``~/force`` (geometry_msgs/WrenchStamped: the force along
``axis``, stamped when the HX711 converted it), ``~/raw`` (geometry_msgs/Vector3Stamped: x the
raw counts, y the counts less the offset, z 1.0 for a saturated code), and, reliable and
transient-local, ``~/calibration`` (the calibration in use, as its file's YAML). Services
``~/tare`` and ``~/calibrate_span`` (std_srvs/Trigger). Health on ``/diagnostics`` at 1 Hz.
Parameters: :data:`PARAMETERS`, tabled in docs/LOAD_CELLS.md.

Neither a clipping code nor a frozen cell is a force: nothing goes out on ``~/force`` while
either lasts, so a force loop fed by this cell goes stale and zeroes its motor, and diagnostics
say ERROR (devices/load_cell_pipeline.py decides; this module wires it to ROS).
"""

from __future__ import annotations

import time

from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from std_srvs.srv import Trigger

from softgrip_ros import conversions
from softgrip_ros.control.realtime import PRIORITY_RANGE
from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import LoadCellCalibration
from softgrip_ros.devices.health import load_cell_health
from softgrip_ros.devices.hx711 import FilterSettings, LoadCellDecoder
from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.load_cell_pipeline import (
    LoadCellCalibrationWorkflow,
    LoadCellPipeline,
    settings_problem,
)
from softgrip_ros.devices.ports import resolve_port
from softgrip_ros.devices.reader import StreamReader
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import ConfigError
from softgrip_ros.nodes._common import run_node
from softgrip_ros.nodes._parameters import Declarer
from softgrip_ros.nodes._sensor import SensorNode
from softgrip_ros.parameters import Param

AXES = ('x', 'y', 'z')
_FIXED = {'read_only': True}
PARAMETERS = (
    Param('port', 'fake_rig:load_cell_grasp', "serial device of the cell's microcontroller; "
          "fake_rig:<name> is the fake rig's port", **_FIXED),
    Param('baud', 500000, 'serial baud rate (our firmware: 500000)', 9600, 4_000_000, **_FIXED),
    Param('protocol', 'binary', 'what the device speaks', choices=protocol.PROTOCOLS,
          **_FIXED),
    Param('ascii_timestamp', True, "ASCII lines start with the device's micros()", **_FIXED),
    Param('channel', 0, 'which count of each frame is this cell', 0, 7, **_FIXED),
    Param('channels', 1, "counts per ASCII line (the board's cells)", 1, 8, **_FIXED),
    Param('latency', 0.0, 'serial latency floor subtracted from stamps, s', 0.0, 0.5,
          **_FIXED),
    Param('rate', 80.0, 'HX711 rate, samples/s: 10 or 80', 10.0, 80.0, **_FIXED),
    Param('frame_id', 'load_cell', 'frame of ~/force', **_FIXED),
    Param('priority', 0, 'SCHED_FIFO priority of the process under ros2 run, where permitted: '
          'a force loop is fed from here (0: normal scheduling)', 0, PRIORITY_RANGE[1],
          **_FIXED),
    Param('axis', 'z', 'axis of frame_id the cell measures along', choices=AXES, **_FIXED),
    Param('sign', 1, '1, or -1 when the cell reads compression as negative', -1, 1, **_FIXED),
    Param('offset', 0.0, 'counts at no load (until a tare or a file)', -2.0 ** 23, 2.0 ** 23,
          **_FIXED),
    Param('scale', 20000.0, 'counts per newton (until a span or a file)', -1e9, 1e9, **_FIXED),
    Param('calibration_file', '', 'YAML file the calibration is loaded from and saved to '
          '(empty: not kept)', **_FIXED),
    Param('median_window', 0, 'median over this many samples against spikes: 0 off, or odd '
          '3..15', 0, 15, **_FIXED),
    Param('lowpass_cutoff', 0.0, 'first-order low-pass, Hz (0 off)', 0.0, 40.0, **_FIXED),
    Param('stale_timeout', 0.5, 'no sample for this long: STALE, s', 0.05, 30.0),
    Param('frozen_samples', 40, 'identical counts in a row that mark a frozen cell: no force '
          'then (0: never)', 0, 100000, **_FIXED),
    Param('tare_samples', 80, 'samples averaged by a tare', 5, 2000),
    Param('span_samples', 80, 'samples averaged by a span', 5, 2000),
    Param('reference_force', 10.0, 'the known force applied for ~/calibrate_span, N', -1000.0,
          1000.0),
    Param('steady_max_stddev', 200.0, 'tare and span refuse a window noisier than this, counts',
          1.0, 1e6),
)


class LoadCellNode(SensorNode):
    """One load cell; see the module docstring."""

    device_name = 'load cell'

    def __init__(self, **kwargs) -> None:
        super().__init__('load_cell', **kwargs)
        self._p = p = Declarer(self).declare_all(PARAMETERS)
        if problem := settings_problem(p):
            raise ConfigError(f'{self.get_name()}: {problem}')
        self.port = resolve_port(p['port'])
        calibration, state = LoadCellCalibrationWorkflow.from_file(
            p['calibration_file'], LoadCellCalibration(p['offset'], p['scale']))
        self.decoder = LoadCellDecoder(p['channel'], p['latency'],
                                       p['protocol'] == 'binary' or p['ascii_timestamp'],
                                       p['rate'])
        self.decoder.stats.warn = self.get_logger().warning
        self.filters = FilterSettings(p['median_window'], p['lowpass_cutoff'], p['rate'])
        self._force_pub = self.create_publisher(WrenchStamped, '~/force',
                                                qos_profile_sensor_data)
        self._raw_pub = self.create_publisher(Vector3Stamped, '~/raw', qos_profile_sensor_data)
        self.start_sensor('~/calibration')
        self.pipeline = LoadCellPipeline(self.decoder, calibration, float(p['sign']),
                                         self.filters, p['frozen_samples'], self._publish_raw,
                                         self._publish_force, self.get_logger())
        self.calibrations = LoadCellCalibrationWorkflow(
            self.pipeline, p['calibration_file'], self.port, self.publish_calibration,
            self.get_logger())
        self.calibrations.state = state
        self.publish_calibration(calibration)
        self._axis = AXES.index(p['axis'])
        self.link = DeviceLink(lambda: SerialPort(self.port, p['baud'], timeout=0.05),
                               backoff=Backoff(initial=0.1, factor=2.0, cap=2.0),
                               on_state=self._link_state)
        parser = protocol.make_parser(p['protocol'], ascii_kind='load_cell',
                                      ascii_channels=p['channels'],
                                      ascii_timestamp=p['ascii_timestamp'])
        self.reader = StreamReader(self.link, parser,
                                   self.guarded(self.pipeline.handle, 'load-cell frames'),
                                   name=f'{self.get_name()}-serial',
                                   on_disconnect=self.decoder.reset)
        # Their own callback group, so that a multi-threaded executor (a user's own, in a
        # process of several nodes) can run diagnostics while a tare or span waits.
        group = MutuallyExclusiveCallbackGroup()
        self._own_services = [
            self.create_service(Trigger, '~/tare', self._tare, callback_group=group),
            self.create_service(Trigger, '~/calibrate_span', self._span, callback_group=group)]
        self.add_post_set_parameters_callback(self._apply)
        self.get_logger().info(
            f'load cell on {self.port} channel {p["channel"]} ({p["protocol"]}, '
            f'{p["rate"]:g} samples/s): force along {"+" if p["sign"] > 0 else "-"}'
            f'{p["axis"]} in {p["frame_id"]}; {state}')
        self.reader.start()

    @property
    def calibration(self) -> LoadCellCalibration:
        """Return the calibration in use."""
        return self.pipeline.calibration

    def _apply(self, params: list[Parameter]) -> None:
        # rclpy has checked read-only flags, types and ranges; the rest take effect here, and
        # every use reads self._p at the time, so the next tare or span sees the new value.
        for param in params:
            if param.name in self._p:
                self._p[param.name] = param.value

    def _alive(self) -> bool:
        return not self.stopping.is_set() and self.context.ok()

    def _tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        p = self._p
        response.success, response.message = self.calibrations.tare(
            p['tare_samples'], p['rate'], p['steady_max_stddev'], self._alive)
        return response

    def _span(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        p = self._p
        response.success, response.message = self.calibrations.span(
            p['span_samples'], p['rate'], p['steady_max_stddev'], p['reference_force'],
            self._alive)
        return response

    def _link_state(self, state: LinkState) -> None:
        self.log_link_state(state, self.port, self.pipeline.reconnected)

    def _publish_raw(self, stamp_ns: int, count: int, less_offset: float,
                     is_saturated: bool) -> None:
        raw = Vector3Stamped(header=conversions.header(stamp_ns, self._p['frame_id']))
        raw.vector.x, raw.vector.y = float(count), float(less_offset)
        raw.vector.z = 1.0 if is_saturated else 0.0
        self._raw_pub.publish(raw)

    def _publish_force(self, stamp_ns: int, newtons: float) -> None:
        force = [0.0, 0.0, 0.0]
        force[self._axis] = newtons
        self._force_pub.publish(conversions.wrench_stamped(
            force, (0.0, 0.0, 0.0), stamp_ns, self._p['frame_id']))

    def check_health(self) -> None:
        """Publish this cell's /diagnostics status."""
        now = time.monotonic()
        pipeline, calibration = self.pipeline, self.pipeline.calibration
        facts = self.reader_facts(pipeline.last_sample_monotonic, now)
        level, text = load_cell_health(facts, pipeline.frozen.frozen,
                                       pipeline.saturated_within(now))
        last = facts.sample_age
        values: dict[str, object] = {
            'port': self.port, 'link': self.link.state.value,
            'rate_hz': round(self.measured_rate(pipeline.published), 1),
            'published': pipeline.published,
            'sample_age_s': 'never' if last is None else round(last, 3),
            'saturated_samples': pipeline.saturated_samples,
            'frozen_samples': pipeline.frozen_samples,
            'calibration': self.calibrations.state, 'offset_counts': calibration.offset,
            'scale_counts_per_n': calibration.scale,
            'filter_delay_s': round(self.filters.delay, 4),
            'stamp_source': self.decoder.clock.source,
            **self.decoder.stats.board_values(),
            'missing_channel': self.decoder.stats.missing_channel,
            'reconnects': self.link.stats.opens, 'last_error': self.link.stats.last_error,
            'out_of_order_dropped': pipeline.order.dropped,
            'internal_errors': self.internal_errors}
        values.update(self.reader.parser.stats.as_dict())
        self.publish_health(f'softgrip load_cell {self.get_name()}', self.port, level, text,
                            values)


def main(args: list[str] | None = None) -> None:
    """Run one load cell until interrupted."""
    run_node('load_cell', LoadCellNode, args)


if __name__ == '__main__':
    main()
