"""`ros2 run softgrip_ros load_cell`: one HX711 load cell, read from its microcontroller.

One instance per cell, each with its own name and calibration file:
``ros2 run softgrip_ros load_cell --ros-args -r __node:=grasp_load_cell --params-file
config/load_cells.yaml``. Publishes ``~/force`` (geometry_msgs/WrenchStamped: the force along
``axis``, stamped when the HX711 converted it), ``~/raw`` (geometry_msgs/Vector3Stamped: x the
raw counts, y the counts less the offset, z 1.0 for a saturated code), and, reliable and
transient-local, ``~/calibration`` (the calibration in use, as its file's YAML). Services
``~/tare`` and ``~/calibrate_span`` (std_srvs/Trigger). Health on ``/diagnostics`` at 1 Hz.

Neither a clipping code nor a frozen cell (``frozen_samples`` identical counts in a row, which a
noisy HX711 never gives) is a force: nothing goes out on ``~/force`` while either lasts, so a
force loop fed by this cell goes stale and zeroes its motor, and diagnostics say ERROR.
"""

from __future__ import annotations

from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import String
from std_srvs.srv import Trigger

from softgrip_ros import conversions
from softgrip_ros.control.realtime import PRIORITY_RANGE
from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import (
    LoadCellCalibration,
    load_load_cell_calibration,
    now_iso,
    save_calibration,
)
from softgrip_ros.devices.clock import epoch_offset_ns
from softgrip_ros.devices.frozen import FrozenDetector
from softgrip_ros.devices.hx711 import (
    FilterSettings,
    ForceConverter,
    LoadCellDecoder,
    SteadyCollector,
    saturated,
    span_scale,
)
from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.ports import resolve_port
from softgrip_ros.devices.reader import StreamReader
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import ConfigError
from softgrip_ros.nodes._common import (
    DIAGNOSTICS_CHECK,
    LATCHED,
    MAX_COLLECTION_WAIT,
    RATE_WINDOW,
    Declarer,
    DiagnosticsGate,
    SampleHandover,
    run_node,
)

AXES = ('x', 'y', 'z')
#: Diagnostics stay at ERROR for this long after the last saturated code.
SATURATION_HOLD = 2.0


class LoadCellNode(Node):
    """One load cell; see the module docstring."""

    @property
    def process_priority(self) -> int:
        """SCHED_FIFO priority for this node's whole process under run_node."""
        return self._p['priority']

    def __init__(self, **kwargs) -> None:
        super().__init__('load_cell', **kwargs)
        self._declare_parameters()
        p = self._p
        self.filters = FilterSettings(p['median_window'], p['lowpass_cutoff'], p['rate'])
        self.calibration = LoadCellCalibration(p['offset'], p['scale'])
        self.calibration_state = 'from parameters'
        self._load_calibration()
        self.converter = self._make_converter()
        self.port = resolve_port(p['port'])
        self.decoder = LoadCellDecoder(p['channel'], p['latency'],
                                       p['protocol'] == 'binary' or p['ascii_timestamp'],
                                       p['rate'])
        self._force_pub = self.create_publisher(WrenchStamped, '~/force',
                                                qos_profile_sensor_data)
        self._raw_pub = self.create_publisher(Vector3Stamped, '~/raw', qos_profile_sensor_data)
        self._calibration_pub = self.create_publisher(String, '~/calibration', LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))
        self._publish_calibration()

        self.published = 0
        self.saturated_samples = 0
        self._last_saturated: float | None = None
        self.frozen = FrozenDetector(p['frozen_samples'])
        self.frozen_samples = 0
        self._last_sample_monotonic: float | None = None
        self._last_stamp_ns: int | None = None
        self._handover = SampleHandover()
        self.out_of_order = 0
        self.internal_errors = 0
        self._internal_reported = 0
        self._last_internal_error = ''
        self._window_start = (time.monotonic(), 0)
        self.measured_rate = 0.0
        self._stopping = False
        self.link = DeviceLink(lambda: SerialPort(self.port, p['baud'], timeout=0.05),
                               backoff=Backoff(initial=0.1, factor=2.0, cap=2.0),
                               on_state=self._link_state)
        parser = protocol.make_parser(p['protocol'], ascii_kind='load_cell',
                                      ascii_channels=p['channels'],
                                      ascii_timestamp=p['ascii_timestamp'])
        self._reader = StreamReader(self.link, parser, self._on_frames,
                                    name=f'{self.get_name()}-serial',
                                    on_disconnect=self.decoder.reset)
        # Their own callback group, so that a multi-threaded executor (a user's own, in a
        # process of several nodes) can run diagnostics while a tare or span waits.
        group = MutuallyExclusiveCallbackGroup()
        self._own_services = [
            self.create_service(Trigger, '~/tare', self._tare, callback_group=group),
            self.create_service(Trigger, '~/calibrate_span', self._span, callback_group=group)]
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(DIAGNOSTICS_CHECK, self._publish_diagnostics)
        self.get_logger().info(
            f'load cell on {self.port} channel {p["channel"]} ({p["protocol"]}, '
            f'{p["rate"]:g} samples/s): force along {"+" if p["sign"] > 0 else "-"}'
            f'{p["axis"]} in {p["frame_id"]}; {self.calibration_state}')
        self._reader.start()

    # Parameters --------------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        d = Declarer(self)
        fixed = {'read_only': True}
        self._p = {
            'port': d.string('port', 'fake_rig:load_cell_grasp', "serial device of the cell's "
                             "microcontroller; fake_rig:<name> is the fake rig's port",
                             **fixed),
            'baud': d.integer('baud', 460800, 'serial baud rate', 9600, 4_000_000, **fixed),
            'protocol': d.string('protocol', 'binary', 'what the device speaks',
                                 choices=protocol.PROTOCOLS, **fixed),
            'ascii_timestamp': d.boolean('ascii_timestamp', True, "ASCII lines start with the "
                                         "device's micros()", **fixed),
            'channel': d.integer('channel', 0, 'which count of each frame is this cell', 0, 7,
                                 **fixed),
            'channels': d.integer('channels', 1, "counts per ASCII line (the board's cells)",
                                  1, 8, **fixed),
            'latency': d.number('latency', 0.0, 'serial latency floor subtracted from stamps, s',
                                0.0, 0.5, **fixed),
            'rate': d.number('rate', 80.0, 'HX711 rate, samples/s: 10 or 80', 10.0, 80.0,
                             **fixed),
            'frame_id': d.string('frame_id', 'load_cell', 'frame of ~/force', **fixed),
            'priority': d.integer('priority', 0, 'SCHED_FIFO priority of the process under '
                                  'ros2 run, where permitted: a force loop is fed from here '
                                  '(0: normal scheduling)', 0, PRIORITY_RANGE[1], **fixed),
            'axis': d.string('axis', 'z', 'axis of frame_id the cell measures along',
                             choices=AXES, **fixed),
            'sign': d.integer('sign', 1, '1, or -1 when the cell reads compression as negative',
                              -1, 1, **fixed),
            'offset': d.number('offset', 0.0, 'counts at no load (until a tare or a file)',
                               -2.0 ** 23, 2.0 ** 23, **fixed),
            'scale': d.number('scale', 20000.0, 'counts per newton (until a span or a file)',
                              -1e9, 1e9, **fixed),
            'calibration_file': d.string('calibration_file', '', 'YAML file the calibration is '
                                         'loaded from and saved to (empty: not kept)', **fixed),
            'median_window': d.integer('median_window', 0, 'median over this many samples '
                                       'against spikes: 0 off, or odd 3..15', 0, 15, **fixed),
            'lowpass_cutoff': d.number('lowpass_cutoff', 0.0, 'first-order low-pass, Hz '
                                       '(0 off)', 0.0, 40.0, **fixed),
            'stale_timeout': d.number('stale_timeout', 0.5, 'no sample for this long: STALE, s',
                                      0.05, 30.0),
            'frozen_samples': d.integer('frozen_samples', 40, 'identical counts in a row that '
                                        'mark a frozen cell: no force then (0: never)', 0,
                                        100000, **fixed),
            'tare_samples': d.integer('tare_samples', 80, 'samples averaged by a tare', 5,
                                      2000),
            'span_samples': d.integer('span_samples', 80, 'samples averaged by a span', 5,
                                      2000),
            'reference_force': d.number('reference_force', 10.0, 'the known force applied for '
                                        '~/calibrate_span, N', -1000.0, 1000.0),
            'steady_max_stddev': d.number('steady_max_stddev', 200.0, 'tare and span refuse a '
                                          'window noisier than this, counts', 1.0, 1e6),
        }
        p = self._p
        if p['rate'] not in (10.0, 80.0):
            raise ConfigError(f'{self.get_name()}: parameter rate must be 10 or 80 (what an '
                              f'HX711 converts at), got {p["rate"]:g}')
        if p['sign'] == 0:
            raise ConfigError(f'{self.get_name()}: parameter sign must be 1 or -1, got 0')
        if p['channel'] >= p['channels'] and p['protocol'] == 'ascii':
            raise ConfigError(f'{self.get_name()}: parameter channel {p["channel"]} is past the '
                              f'{p["channels"]} counts per line (channels)')
        if p['scale'] == 0.0:
            raise ConfigError(f'{self.get_name()}: parameter scale must not be zero')

    def _apply(self, params: list[Parameter]) -> None:
        # rclpy has checked read-only flags, types and ranges; the rest take effect here, and
        # every use reads self._p at the time, so the next tare or span sees the new value.
        for param in params:
            if param.name in self._p:
                self._p[param.name] = param.value

    def _make_converter(self) -> ForceConverter:
        return ForceConverter(self.calibration.offset, self.calibration.scale,
                              float(self._p['sign']), self.filters)

    # Calibration -------------------------------------------------------------------------------

    def _load_calibration(self) -> None:
        path = self._p['calibration_file']
        if not path:
            return
        if not Path(path).expanduser().exists():
            self.calibration_state = f'from parameters (no file at {path} yet)'
            return
        self.calibration = load_load_cell_calibration(path)  # a bad file: one line, no node
        self.calibration_state = f'loaded from {path}'

    def _publish_calibration(self) -> None:
        self._calibration_pub.publish(String(data=self.calibration.to_yaml()))

    def _collect(self, samples: int) -> tuple[float | None, str]:
        # The reader thread feeds the collection; this waits for it, bounded.
        wait = samples / self._p['rate'] * 2.0 + 2.0
        if wait > MAX_COLLECTION_WAIT:
            return None, (f'{samples} samples at {self._p["rate"]:g} samples/s would take '
                          f'{wait:.0f} s; ask for fewer')
        collection = self._handover.begin(SteadyCollector(samples,
                                                          self._p['steady_max_stddev']))
        if not collection.wait(wait, lambda: not self._stopping and self.context.ok()):
            self._handover.cancel(collection)
            return None, f'no samples arrived in {wait:.0f} s'
        if collection.superseded:
            return None, 'superseded by a newer request'
        return collection.collector.mean()

    def _adopt(self, calibration: LoadCellCalibration, what: str) -> str:
        self.calibration = calibration
        self.converter = self._make_converter()
        self.calibration_state = what
        path = self._p['calibration_file']
        note = ''
        if path:
            try:
                save_calibration(calibration, path)
                note = f', saved to {path}'
            except ConfigError as exc:
                note = f', not saved: {exc}'
                self.get_logger().error(str(exc))
        self._publish_calibration()
        return note

    def _tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        mean, why = self._collect(self._p['tare_samples'])
        if mean is None:
            response.success, response.message = False, f'tare refused: {why}'
            return response
        old = self.calibration
        note = self._adopt(LoadCellCalibration(mean, old.scale, now_iso(), old.spanned,
                                               old.reference_force, self.port), 'tared')
        response.success = True
        response.message = f'offset {mean:.0f} counts{note}'
        self.get_logger().info(f'tared: {response.message}')
        return response

    def _span(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        reference = self._p['reference_force']
        mean, why = self._collect(self._p['span_samples'])
        if mean is None:
            response.success, response.message = False, f'span refused: {why}'
            return response
        old = self.calibration
        try:
            scale = span_scale(mean, old.offset, reference * self._p['sign'],
                               self._p['steady_max_stddev'] / 10.0)
        except ConfigError as exc:
            response.success, response.message = False, f'span refused: {exc}'
            return response
        note = self._adopt(LoadCellCalibration(old.offset, scale, old.tared, now_iso(),
                                               reference, self.port), 'spanned')
        response.success = True
        response.message = f'scale {scale:.2f} counts/N from {reference:g} N{note}'
        self.get_logger().info(f'span: {response.message}')
        return response

    # Samples -----------------------------------------------------------------------------------

    def _link_state(self, state: LinkState) -> None:
        if self._stopping:
            return
        if state is LinkState.CONNECTED:
            self.get_logger().info(f'load cell connected: {self.port}')
            self.converter.reset()
            self.frozen.reset()  # a replugged cell starts a new run of readings
        else:
            self.get_logger().warning(f'load cell disconnected: {self.link.stats.last_error}; '
                                      'retrying with backoff', throttle_duration_sec=5.0)

    def _on_frames(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        # A bug here must not end the reader thread silently: count it, say it (throttled),
        # show it in diagnostics, and go on with the next frames.
        try:
            self._handle(frames, arrival_ns)
        except Exception as exc:  # noqa: BLE001 - reported, and the thread lives on
            if not self.context.ok():
                return  # shutting down (SIGINT took the context first): nothing to report
            self.internal_errors += 1
            self._last_internal_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'handling load-cell frames failed: '
                                    f'{self._last_internal_error}', throttle_duration_sec=5.0)

    def _handle(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        p = self._p
        axis = AXES.index(p['axis'])
        # Stamps are monotonic (ordered, and deaf to wall-clock steps) until published.
        epoch_ns = epoch_offset_ns()
        for stamp_ns, count in self.decoder.decode(frames, arrival_ns):
            if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
                self.out_of_order += 1
                continue  # never a sample stamped before the one already published
            self._last_stamp_ns = stamp_ns
            if self._handover.active:
                self._handover.offer(count)
            calibration = self.calibration
            is_saturated = saturated(count)
            raw = Vector3Stamped(header=conversions.header(stamp_ns + epoch_ns,
                                                           p['frame_id']))
            raw.vector.x, raw.vector.y = float(count), float(count - calibration.offset)
            raw.vector.z = 1.0 if is_saturated else 0.0
            self._raw_pub.publish(raw)
            self._last_sample_monotonic = time.monotonic()
            # A clipping code repeats exactly: it is saturation (below), not a frozen cell.
            if not is_saturated and self.frozen.update(count):
                self.frozen_samples += 1
                self.get_logger().error(f'load cell frozen: {self.frozen.repeats} identical '
                                        'counts in a row; no force published',
                                        throttle_duration_sec=5.0)
                self.converter.reset()
                continue
            if is_saturated:
                # A clipping code is not a force: nothing goes out on ~/force, and the filters
                # start again after it.
                self.saturated_samples += 1
                self._last_saturated = self._last_sample_monotonic
                self.get_logger().warning('load cell saturated: the HX711 reads full scale',
                                          throttle_duration_sec=5.0)
                self.converter.reset()
                continue
            force = [0.0, 0.0, 0.0]
            force[axis] = self.converter(count)
            self._force_pub.publish(conversions.wrench_stamped(
                force, (0.0, 0.0, 0.0), stamp_ns + epoch_ns, p['frame_id']))
            self.published += 1

    # Diagnostics -------------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        start, count = self._window_start
        if now - start >= RATE_WINDOW:   # over a whole second, however often health is checked
            self.measured_rate = (self.published - count) / (now - start)
            self._window_start = (now, self.published)
        stats = self._reader.parser.stats
        age = (None if self._last_sample_monotonic is None
               else now - self._last_sample_monotonic)
        values: dict[str, object] = {
            'port': self.port, 'link': self.link.state.value,
            'rate_hz': round(self.measured_rate, 1), 'published': self.published,
            'sample_age_s': 'never' if age is None else round(age, 3),
            'saturated_samples': self.saturated_samples, 'frozen_samples': self.frozen_samples,
            'calibration': self.calibration_state, 'offset_counts': self.calibration.offset,
            'scale_counts_per_n': self.calibration.scale,
            'filter_delay_s': round(self.filters.delay, 4),
            'stamp_source': self.decoder.clock.source,
            'device_errors': self.decoder.stats.device_errors,
            'missing_channel': self.decoder.stats.missing_channel,
            'reconnects': self.link.stats.opens, 'last_error': self.link.stats.last_error,
            'out_of_order_dropped': self.out_of_order, 'internal_errors': self.internal_errors}
        values.update(stats.as_dict())
        level, text = DiagnosticStatus.OK, 'streaming'
        if not self._stopping and (self._reader.error is not None or not self._reader.running):
            level = DiagnosticStatus.ERROR
            text = (f'the serial reader stopped: {self._reader.error!r}'
                    if self._reader.error is not None else 'the serial reader is not running')
        elif self.internal_errors > self._internal_reported:
            level = DiagnosticStatus.ERROR
            text = f'frame handling failed: {self._last_internal_error}'
        elif self.link.state is LinkState.DISCONNECTED:
            level, text = DiagnosticStatus.ERROR, f'disconnected: {self.link.stats.last_error}'
        elif self.frozen.frozen and age is not None and age <= self._p['stale_timeout']:
            level = DiagnosticStatus.ERROR
            # (The run's length is in the values: a message that changed at every check
            # would be sent at every check.)
            text = 'readings frozen: identical counts in a row; no force published'
        elif self._last_saturated is not None and now - self._last_saturated < SATURATION_HOLD:
            level, text = DiagnosticStatus.ERROR, 'saturated: the HX711 reads full scale'
        elif age is None or age > self._p['stale_timeout']:
            level, text = DiagnosticStatus.STALE, 'no recent samples'
        self._internal_reported = self.internal_errors
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(
            f'softgrip load_cell {self.get_name()}', self.port, level, text, values))
        self._diagnostics_pub.publish(msg)

    def destroy_node(self) -> None:
        """Stop and join the reader thread, close the port, then destroy the node."""
        self._stopping = True
        self._reader.stop()
        self.link.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run one load cell until interrupted."""
    run_node('load_cell', LoadCellNode, args)


if __name__ == '__main__':
    main()
