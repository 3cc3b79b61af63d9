"""`ros2 run softgrip_ros imu_driver`: the cube's MPU6050, over I2C, serial, or simulated.

Publishes ``imu/data_raw`` (sensor_msgs/Imu, calibrated rates and specific force, no
orientation), ``imu/data`` (the same with orientation from the gravity-aided filter),
``imu/temperature`` and, reliable and transient-local so bags and late subscribers get it,
``imu/calibration`` (the calibration in use, as the YAML text of its file). Services:
``~/calibrate`` and ``~/set_reference`` (std_srvs/Trigger). Health on ``/diagnostics`` at 1 Hz.

Transports (``transport``): ``i2c`` (smbus2 on /dev/i2c-<i2c_bus>), ``serial`` (a
microcontroller forwarding the chip's registers in docs/PROTOCOL.md; the fake rig's ``imu``
port by default) and ``sim`` (the fake MPU6050 on an in-process bus). The device is read in a
dedicated thread, never by an rclpy timer; samples are published from it, stamped at the time
they were taken.
"""

from __future__ import annotations

from collections.abc import Callable
import math
from pathlib import Path
import random
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, Temperature
from std_msgs.msg import String
from std_srvs.srv import Trigger

from softgrip_ros import conversions
from softgrip_ros.control.realtime import PRIORITY_RANGE
from softgrip_ros.devices import protocol
from softgrip_ros.devices.calibration import (
    ACCEL_MODES,
    ImuCalibration,
    StillCalibrator,
    load_calibration,
    save_calibration,
)
from softgrip_ros.devices.clock import epoch_offset_ns
from softgrip_ros.devices.frozen import FrozenDetector
from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.mpu6050 import ImuConfig, ImuFrameDecoder, Mpu6050, StampedSample
from softgrip_ros.devices.orientation_estimator import FilterGains, OrientationFilter
from softgrip_ros.devices.ports import resolve_port
from softgrip_ros.devices.reader import StreamReader
from softgrip_ros.devices.transport import I2CDevice, SerialPort, SMBusDevice
from softgrip_ros.errors import ConfigError, DeviceError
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

TRANSPORTS = ('i2c', 'serial', 'sim')
#: Identical consecutive readings that mark a frozen sensor: real data always carries noise.
FROZEN_AFTER = 50
#: s a sample of a burst may be held back to publish the burst at its sampling pace.
PACE_LIMIT = 0.006


class ImuDriverNode(Node):
    """The MPU6050 driver node; see the module docstring.

    ``i2c_factory`` replaces how the I2C device is opened (tests inject a simulated bus with
    its own motion; the ``sim`` transport uses one by default).
    """

    @property
    def process_priority(self) -> int:
        """SCHED_FIFO priority for this node's whole process under run_node."""
        return self._p['priority']

    def __init__(self, *, i2c_factory: Callable[[], I2CDevice] | None = None,
                 **kwargs) -> None:
        super().__init__('imu_driver', **kwargs)
        self._declare_parameters()
        p = self._p
        self.config = ImuConfig(rate=p['rate'], dlpf=p['dlpf'], gyro_range=p['gyro_range'],
                                accel_range=p['accel_range'])
        self.filter = OrientationFilter(FilterGains(
            p['filter_gain'], p['filter_bias_gain'], p['filter_accel_rejection']))
        self._raw_out = self._data_out = None
        self._make_templates()
        self._raw_pub = self.create_publisher(Imu, 'imu/data_raw', qos_profile_sensor_data)
        self._data_pub = self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
        self._temperature_pub = self.create_publisher(Temperature, 'imu/temperature',
                                                      qos_profile_sensor_data)
        self._calibration_pub = self.create_publisher(String, 'imu/calibration', LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))

        # State shared with the reader thread: plain attributes, swapped whole.
        self.calibration = ImuCalibration()
        self.calibration_state = 'none'
        self._handover = SampleHandover()
        self._services_group = MutuallyExclusiveCallbackGroup()
        self._filter_reset_due = False
        self.out_of_order = 0
        self.internal_errors = 0
        self._last_internal_error = ''
        self._internal_reported = 0
        self._last_published_ns: int | None = None
        self.published = 0
        self.read_errors = 0
        self.reinitialisations = 0
        self._consecutive_errors = 0
        self._last_stamp_ns: int | None = None
        self._last_sample_monotonic: float | None = None
        self._next_temperature_ns = 0
        self._temperature_period_ns = round(1e9 / p['temperature_rate'])
        self.frozen = FrozenDetector(FROZEN_AFTER)
        self._window_start = (time.monotonic(), 0)
        self.measured_rate = 0.0
        self._load_calibration()

        self._stop = threading.Event()
        self.hardware_id = ''
        self._driver: Mpu6050 | None = None
        self._decoder: ImuFrameDecoder | None = None
        self._reader: StreamReader | None = None
        self._thread: threading.Thread | None = None
        self.link = self._make_link(i2c_factory)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        # Their own callback group, so that a multi-threaded executor (a user's own, in a
        # process of several nodes) can run diagnostics while a calibration waits.
        self._own_services = [
            self.create_service(Trigger, '~/calibrate', self._calibrate_service,
                                callback_group=self._services_group),
            self.create_service(Trigger, '~/set_reference', self._reference_service,
                                callback_group=self._services_group),
            self.create_service(Trigger, '~/reset_orientation', self._reset_orientation,
                                callback_group=self._services_group)]
        self.create_timer(DIAGNOSTICS_CHECK, self._publish_diagnostics)
        self.get_logger().info(
            f'MPU6050 over {p["transport"]} ({self.hardware_id}) at {self.config.rate:g} Hz, '
            f'dlpf {self.config.dlpf}, +-{self.config.gyro_range} deg/s, '
            f'+-{self.config.accel_range} g'
            + (', FIFO' if self.config.use_fifo and p['transport'] != 'serial' else ''))
        if p['calibrate_on_start']:
            # Over what the file gave, if anything: a refused start-up calibration (the cube
            # moved) leaves the saved one in use.
            threading.Thread(target=self._calibrate_on_start, name='imu-calibration',
                             daemon=True).start()
        if self._reader is not None:
            self._reader.start()
        else:
            self._thread = threading.Thread(target=self._run_i2c, name='imu-i2c', daemon=True)
            self._thread.start()

    # Parameters --------------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        d = Declarer(self)
        fixed = {'read_only': True}
        self._p = {
            'transport': d.string('transport', 'i2c', 'how the chip is reached',
                                  choices=TRANSPORTS, **fixed),
            'i2c_bus': d.integer('i2c_bus', 1, 'I2C bus number: /dev/i2c-<n>', 0, 255, **fixed),
            'i2c_address': d.integer('i2c_address', 0x68, 'I2C address: 104 (0x68, AD0 low) or '
                                     '105 (0x69, AD0 high)', 0x03, 0x77, **fixed),
            'accept_who_am_i': d.integers('accept_who_am_i', [0x68], 'WHO_AM_I values accepted '
                                          '(a clone answering another value is refused unless '
                                          'listed)', **fixed),
            'port': d.string('port', '', 'serial device of the microcontroller; fake_rig:<name> '
                             "is the fake rig's port in its default run directory (empty: "
                             'fake_rig:imu)', **fixed),
            'baud': d.integer('baud', 460800, 'serial baud rate', 9600, 4_000_000, **fixed),
            'protocol': d.string('protocol', 'binary', 'what the serial device speaks',
                                 choices=protocol.PROTOCOLS, **fixed),
            'ascii_timestamp': d.boolean('ascii_timestamp', True, 'ASCII lines start with the '
                                         "device's micros()", **fixed),
            'latency': d.number('latency', 0.0, 'serial transport latency floor subtracted from '
                                'stamps, s', 0.0, 0.5, **fixed),
            'rate': d.number('rate', 1000.0, 'sample rate, Hz: the chip makes 1000 / (1 + n) '
                             '(8000 / (1 + n) with dlpf 0)', 4.0, 1000.0, **fixed),
            'dlpf': d.integer('dlpf', 3, 'DLPF_CFG 0..6 (3: 44 Hz accel, 42 Hz gyro)', 0, 6,
                              **fixed),
            'gyro_range': d.integer('gyro_range', 250, 'gyro full scale, deg/s: 250, 500, 1000 '
                                    'or 2000', 250, 2000, **fixed),
            'accel_range': d.integer('accel_range', 2, 'accelerometer full scale, g: 2, 4, 8 '
                                     'or 16', 2, 16, **fixed),
            'frame_id': d.string('frame_id', 'imu_link', 'frame of the IMU messages', **fixed),
            'priority': d.integer('priority', 0, 'SCHED_FIFO priority of the process under '
                                  'ros2 run, where permitted: the estimator needs its samples '
                                  'fresh (0: normal scheduling)', 0, PRIORITY_RANGE[1],
                                  **fixed),
            'linear_acceleration_stddev': d.number(
                'linear_acceleration_stddev', 0.03, 'm/s^2, for the covariance', 0.0, 10.0),
            'angular_velocity_stddev': d.number(
                'angular_velocity_stddev', 0.001, 'rad/s, for the covariance', 0.0, 1.0),
            'orientation_stddev': d.number(
                'orientation_stddev', 0.01, 'rad, for imu/data orientation covariance', 0.0,
                math.pi),
            'temperature_rate': d.number('temperature_rate', 10.0, 'imu/temperature rate, Hz',
                                         0.1, 100.0, **fixed),
            'stale_timeout': d.number('stale_timeout', 0.1, 'no sample for this long: '
                                      'diagnostics report STALE, s', 0.005, 10.0),
            'i2c_retries': d.integer('i2c_retries', 3, 'failed reads in a row before the chip '
                                     'is re-initialised', 0, 20),
            'calibration_file': d.string('calibration_file', '', 'YAML file the calibration is '
                                         'loaded from and saved to (empty: not kept)',
                                         **fixed),
            'calibrate_on_start': d.boolean('calibrate_on_start', False,
                                            'calibrate as soon as samples arrive', **fixed),
            'calibration_samples': d.integer('calibration_samples', 1000, 'samples averaged '
                                             'by a calibration', 10, 50000),
            'calibration_accel_mode': d.string(
                'calibration_accel_mode', 'none', 'accelerometer offsets: none, or known_up '
                '(the IMU z axis is straight up while calibrating)', choices=ACCEL_MODES),
            'calibration_max_gyro_stddev': d.number(
                'calibration_max_gyro_stddev', 0.005, 'still-check threshold, rad/s',
                1e-5, 1.0),
            'filter_gain': d.number('filter_gain', 1.0, 'tilt correction towards gravity, 1/s',
                                    0.0, 100.0),
            'filter_bias_gain': d.number('filter_bias_gain', 0.05, 'gyro bias learning, 1/s^2',
                                         0.0, 10.0),
            'filter_accel_rejection': d.number(
                'filter_accel_rejection', 0.1, 'ignore the accelerometer while |a| is off 1 g '
                'by more than this fraction', 0.0, 1.0),
            'sim_seed': d.integer('sim_seed', 0, 'seed of the simulated chip (transport sim)',
                                  0, 2 ** 31 - 1, **fixed),
        }
        if self._p['transport'] == 'serial' and self._p['protocol'] == 'ascii':
            self.get_logger().info('ASCII lines: 7 comma-separated MPU6050 counts per line')

    def _make_templates(self) -> None:
        p = self._p
        self._raw_out = conversions.ImuEncoder(conversions.imu_template(
            p['frame_id'], p['linear_acceleration_stddev'], p['angular_velocity_stddev'], None))
        self._data_out = conversions.ImuEncoder(conversions.imu_template(
            p['frame_id'], p['linear_acceleration_stddev'], p['angular_velocity_stddev'],
            p['orientation_stddev']))

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        # rclpy has checked types and ranges; what is left is what only we know.
        for param in params:
            if param.name == 'calibration_accel_mode' and param.value not in ACCEL_MODES:
                return SetParametersResult(
                    successful=False, reason=f'calibration_accel_mode must be one of '
                    f'{", ".join(ACCEL_MODES)}')
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        names = set()
        for param in params:
            if param.name in self._p:
                self._p[param.name] = param.value
                names.add(param.name)
        if names & {'linear_acceleration_stddev', 'angular_velocity_stddev',
                    'orientation_stddev'}:
            self._make_templates()
        if names & {'filter_gain', 'filter_bias_gain', 'filter_accel_rejection'}:
            self.filter.gains = FilterGains(self._p['filter_gain'], self._p['filter_bias_gain'],
                                            self._p['filter_accel_rejection'])

    # The device --------------------------------------------------------------------------------

    def _make_link(self, i2c_factory: Callable[[], I2CDevice] | None) -> DeviceLink:
        p = self._p
        backoff = Backoff(initial=0.1, factor=2.0, cap=2.0)
        if p['transport'] == 'serial':
            port = resolve_port(p['port'] or 'fake_rig:imu')
            self.hardware_id = port
            self._decoder = ImuFrameDecoder(
                self.config, p['latency'],
                device_timestamps=p['protocol'] == 'binary' or p['ascii_timestamp'])
            link = DeviceLink(lambda: SerialPort(port, p['baud'], timeout=0.05),
                              backoff=backoff, on_state=self._link_state)
            parser = protocol.make_parser(p['protocol'], ascii_kind='imu',
                                          ascii_timestamp=p['ascii_timestamp'])
            self._reader = StreamReader(link, parser, self._on_frames, name='imu-serial',
                                        on_disconnect=self._decoder.reset)
            return link
        if i2c_factory is None:
            if p['transport'] == 'sim':
                from softgrip_ros.sim.imu_bus import SimulatedImuBus  # only sim needs it

                seed = p['sim_seed']

                def i2c_factory() -> I2CDevice:
                    return SimulatedImuBus(seed=seed)
            else:
                bus, address = p['i2c_bus'], p['i2c_address']

                def i2c_factory() -> I2CDevice:
                    return SMBusDevice(bus, address)
        self.hardware_id = (f'i2c-{p["i2c_bus"]}@0x{p["i2c_address"]:02x}'
                            if p['transport'] == 'i2c' else 'simulated MPU6050')
        self._driver = Mpu6050(self.config, p['accept_who_am_i'])
        return DeviceLink(i2c_factory, initialise=self._driver.initialise, backoff=backoff,
                          on_state=self._link_state)

    def _link_state(self, state: LinkState) -> None:
        if self._stop.is_set():
            return  # closing on shutdown: nothing to report
        if state is LinkState.CONNECTED:
            self.get_logger().info(f'IMU connected: {self.hardware_id}')
            self.frozen.reset()  # a replugged sensor starts a new run of readings
        else:
            self.get_logger().warning(
                f'IMU disconnected: {self.link.stats.last_error}; retrying with backoff',
                throttle_duration_sec=5.0)

    def _run_i2c(self) -> None:
        driver, link = self._driver, self.link
        self._fifo_suspect = False
        # Poll so that a few samples wait per read: fewer transfers, and the FIFO (73 samples
        # at 1 kHz) is far from full. Without the FIFO, poll at twice the rate.
        poll = (min(max(5.0 / self.config.rate, 0.002), 0.02) if self.config.use_fifo
                else 0.5 / self.config.rate)
        next_poll = time.monotonic()
        dither = random.Random(0)
        while not self._stop.is_set():
            if not link.ensure_open():
                self._stop.wait(max(link.seconds_until_attempt(), 0.01))
                continue
            try:
                if self._fifo_suspect:
                    driver.reset_fifo()
                    self._fifo_suspect = False
                samples = driver.read()
            except DeviceError as exc:
                self._read_failed(exc)
                continue
            self._consecutive_errors = 0
            if samples:
                self._handle_safely(samples)
            # Dithered: polls locked to the sample period would always see the newest sample
            # at the same age, and the stamp envelope could not find when it was taken.
            next_poll += poll * (0.5 + dither.random())
            delay = next_poll - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)  # cheaper to wake from than Event.wait at 200 polls a second
            else:
                next_poll = time.monotonic()  # late (a slow bus): do not try to catch up

    def _read_failed(self, exc: DeviceError) -> None:
        # Bounded retries: a burst of NACKs from motor noise passes; a chip that keeps failing
        # is re-initialised through the link, with backoff, never in a tight loop.
        self.read_errors += 1
        self._consecutive_errors += 1
        self.get_logger().warning(f'IMU read failed: {exc}', throttle_duration_sec=2.0)
        if self._consecutive_errors > self._p['i2c_retries']:
            self._consecutive_errors = 0
            self.reinitialisations += 1
            self.link.fail(exc)
            self._restart_stream()
            return
        # 2, 4, 8 ... ms, at most 50 ms: short enough that a burst of noise costs few samples.
        self._stop.wait(min(0.001 * 2 ** self._consecutive_errors, 0.05))
        # A failed transfer may have taken bytes from the FIFO: its 14-byte alignment is
        # unknown until it is reset, and nothing is read from it before that succeeds.
        self._fifo_suspect = self.config.use_fifo
        self._restart_stream()

    def _restart_stream(self) -> None:
        # Samples after a gap are not integrated across it.
        self._last_stamp_ns = None

    def _on_frames(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        samples = self._decoder.decode(frames, arrival_ns)
        if samples:
            self._handle_safely(samples)

    def _handle_safely(self, samples: list[StampedSample]) -> None:
        # A bug here must not end the reader thread silently: count it, say it (throttled),
        # show it in diagnostics, and go on with the next samples.
        try:
            self._handle(samples)
        except Exception as exc:  # noqa: BLE001 - reported, and the thread lives on
            if not self.context.ok():
                return  # shutting down (SIGINT took the context first): nothing to report
            self.internal_errors += 1
            self._last_internal_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'handling IMU samples failed: {self._last_internal_error}',
                                    throttle_duration_sec=5.0)

    # Samples -----------------------------------------------------------------------------------

    def _handle(self, samples: list[StampedSample]) -> None:
        if self._filter_reset_due:
            self._filter_reset_due = False
            self.filter.reset()  # its bias estimate was learnt against the old calibration
        calibration = self.calibration
        gb, ao = calibration.gyro_bias, calibration.accel_offset
        raw, data = self._raw_out.encode, self._data_out.encode
        handover = self._handover
        # A read brings a burst (a board sends on its USB poll, a FIFO is read in blocks):
        # published at once, its samples reach a default sensor-data subscriber (depth 5)
        # faster than it takes them, as `ros2 topic hz` shows. Each is published as far
        # after the first as it was sampled after it, unless that is more than PACE_LIMIT
        # after the read (a driver catching up publishes at once).
        first_ns, read_at = samples[0][0], time.monotonic()
        # Stamps are monotonic (ordered, and deaf to wall-clock steps) until published.
        epoch_ns = epoch_offset_ns()
        for stamp_ns, sample in samples:
            due = read_at + (stamp_ns - first_ns) * 1e-9
            wait = due - time.monotonic()
            if 0.0 < wait and due - read_at <= PACE_LIMIT:
                time.sleep(wait)
            accel, gyro = sample.accel, sample.gyro
            if handover.active:
                handover.offer(gyro, accel)
            self.frozen.update((accel, gyro))
            accel = (accel[0] - ao[0], accel[1] - ao[1], accel[2] - ao[2])
            gyro = (gyro[0] - gb[0], gyro[1] - gb[1], gyro[2] - gb[2])
            published = self._last_published_ns
            if published is not None and stamp_ns <= published:
                self.out_of_order += 1
                continue  # never publish a sample stamped before the previous one
            last = self._last_stamp_ns
            self.filter.update(gyro, accel, 0.0 if last is None else (stamp_ns - last) * 1e-9)
            self._last_stamp_ns = self._last_published_ns = stamp_ns
            self._raw_pub.publish(raw(stamp_ns + epoch_ns, accel, gyro))
            self._data_pub.publish(data(stamp_ns + epoch_ns, accel, gyro,
                                        self.filter.orientation()))
            if stamp_ns >= self._next_temperature_ns:
                self._next_temperature_ns = stamp_ns + self._temperature_period_ns
                self._temperature_pub.publish(conversions.temperature(
                    stamp_ns + epoch_ns, sample.temperature, self._p['frame_id']))
            self.published += 1
        self._last_sample_monotonic = time.monotonic()

    # Calibration -------------------------------------------------------------------------------

    def _load_calibration(self) -> None:
        path = self._p['calibration_file']
        if not path:
            self._publish_calibration()
            return
        if not Path(path).expanduser().exists():
            self.get_logger().info(f'no calibration at {path} yet: call ~/calibrate to make one')
            self._publish_calibration()
            return
        self.calibration = load_calibration(path)  # a bad file stops the node with one line
        self.calibration_state = f'loaded from {path}'
        self.get_logger().info(f'calibration loaded from {path}: gyro bias '
                               f'{[round(v, 5) for v in self.calibration.gyro_bias]} rad/s')
        self._publish_calibration()

    def _publish_calibration(self) -> None:
        self._calibration_pub.publish(String(data=self.calibration.to_yaml()))

    def _calibrate(self) -> tuple[bool, str]:
        """Collect, check and adopt a calibration; return (success, message). Blocks."""
        p = self._p
        wait = p['calibration_samples'] / self.config.rate * 2.0 + 2.0
        if wait > MAX_COLLECTION_WAIT:
            return False, (f'{p["calibration_samples"]} samples at {self.config.rate:g} Hz '
                           f'would take {wait:.0f} s; lower calibration_samples')
        collection = self._handover.begin(StillCalibrator(
            samples=p['calibration_samples'], max_gyro_stddev=p['calibration_max_gyro_stddev'],
            accel_mode=p['calibration_accel_mode'], device=self.hardware_id))
        previous_state, self.calibration_state = self.calibration_state, 'calibrating'
        if previous_state == 'calibrating':
            previous_state = 'none'
        if not collection.wait(wait, self._alive):
            self._handover.cancel(collection)
            if not self._handover.active:
                self.calibration_state = previous_state
            return False, (f'no samples arrived in {wait:.0f} s' if self._alive()
                           else 'shutting down')
        if collection.superseded:
            return False, 'superseded by a newer calibration request'
        result = collection.collector.result()
        if result.calibration is None:
            self.calibration_state = f'failed: {result.message}'
            self.get_logger().warning(f'calibration failed: {result.message}')
            return False, result.message
        self.calibration = result.calibration
        self._filter_reset_due = True
        self.calibration_state = 'calibrated'
        path = p['calibration_file']
        if path:
            try:
                save_calibration(result.calibration, path)
                self.calibration_state = f'calibrated, saved to {path}'
            except ConfigError as exc:
                self.calibration_state = f'calibrated, not saved: {exc}'
                self.get_logger().error(str(exc))
        self.get_logger().info(f'calibrated: {result.message}')
        self._publish_calibration()
        return True, result.message

    def _alive(self) -> bool:
        return not self._stop.is_set() and self.context.ok()

    def _calibrate_on_start(self) -> None:
        # The clock starts at the first sample: a device that takes a while to appear (backoff,
        # a fake rig started later) must not use up the calibration's time.
        while self._alive() and self._last_sample_monotonic is None:
            self._stop.wait(0.05)
        if not self._alive():
            return
        ok, message = self._calibrate()
        (self.get_logger().info if ok else self.get_logger().warning)(
            f'start-up calibration: {message}')

    def _calibrate_service(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        # Waits here for the samples: the reader thread collects them, so publishing goes on.
        response.success, response.message = self._calibrate()
        return response

    def _reference_service(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        if not self.filter.initialised:
            response.success, response.message = False, 'no orientation yet: no samples'
            return response
        self.filter.set_reference()
        response.success, response.message = True, 'orientation reference set to the current one'
        return response

    def _reset_orientation(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        # After the cube was seated again by hand (or the fake rig's reset_cube), the filter's
        # tilt is wrong until the accelerometer pulls it back: level it again from the next
        # sample instead. Yaw starts from zero again, and the reference is cleared with it.
        self.filter.reset()
        self.filter.clear_reference()
        response.success = True
        response.message = ('orientation re-levelled from the accelerometer; yaw and '
                            'reference reset')
        self.get_logger().info(f'reset_orientation: {response.message}')
        return response

    # Diagnostics -------------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        start, count = self._window_start
        if now - start >= RATE_WINDOW:   # over a whole second, however often health is checked
            self.measured_rate = (self.published - count) / (now - start)
            self._window_start = (now, self.published)
        values: dict[str, object] = {
            'transport': self._p['transport'], 'link': self.link.state.value,
            'configured_rate_hz': self.config.rate, 'rate_hz': round(self.measured_rate, 1),
            'published': self.published, 'read_errors': self.read_errors,
            'reinitialisations': self.reinitialisations, 'calibration': self.calibration_state,
            'gyro_bias_rad_s': [round(v, 6) for v in self.calibration.gyro_bias],
            'filter_rejected': self.filter.rejected, 'last_error': self.link.stats.last_error,
            'out_of_order_dropped': self.out_of_order, 'internal_errors': self.internal_errors}
        if self._driver is not None:
            stats = self._driver.stats
            values.update(fifo_overflows=stats.fifo_overflows, lost_samples=stats.lost_samples,
                          fifo_resets=stats.fifo_resets,
                          who_am_i=(f'0x{self._driver.who_am_i:02x}'
                                    if self._driver.who_am_i is not None else 'unread'))
        if self._reader is not None:
            values.update(self._reader.parser.stats.as_dict())
            values.update(device_errors=self._decoder.stats.device_errors,
                          stamp_source=self._decoder.clock.source)
        age = (None if self._last_sample_monotonic is None
               else now - self._last_sample_monotonic)
        values['sample_age_s'] = 'never' if age is None else round(age, 3)
        level, text = DiagnosticStatus.OK, 'streaming'
        dead = self._reader_failure()
        if dead:
            level, text = DiagnosticStatus.ERROR, dead
        elif self.internal_errors > self._internal_reported:
            level = DiagnosticStatus.ERROR
            text = f'sample handling failed: {self._last_internal_error}'
        elif self.link.state is LinkState.DISCONNECTED:
            level, text = DiagnosticStatus.ERROR, f'disconnected: {self.link.stats.last_error}'
        elif age is None or age > self._p['stale_timeout']:
            level, text = DiagnosticStatus.STALE, 'no recent samples'
        elif self.frozen.frozen:
            level, text = DiagnosticStatus.WARN, 'readings frozen: the sensor repeats itself'
        elif self.calibration_state.startswith('failed'):
            level, text = DiagnosticStatus.WARN, f'calibration {self.calibration_state}'
        self._internal_reported = self.internal_errors
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(
            'softgrip imu_driver', self.hardware_id, level, text, values))
        self._diagnostics_pub.publish(msg)

    def _reader_failure(self) -> str:
        # The reader thread is meant to live as long as the node: if it is gone, say why.
        if self._stop.is_set():
            return ''
        if self._reader is not None:
            if self._reader.error is not None:
                return f'the serial reader stopped: {self._reader.error!r}'
            return '' if self._reader.running else 'the serial reader is not running'
        if self._thread is not None and not self._thread.is_alive():
            return 'the I2C reader thread stopped'
        return ''

    def destroy_node(self) -> None:
        """Stop and join the reader thread, release the device, then destroy the node."""
        self._stop.set()
        if self._reader is not None:
            self._reader.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.link.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the IMU driver until interrupted."""
    run_node('imu_driver', ImuDriverNode, args)


if __name__ == '__main__':
    main()
