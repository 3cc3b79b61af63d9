"""`ros2 run softgrip_ros stiffness_estimator`: the contact-stiffness model, live on the rig.

``ros2 run softgrip_ros stiffness_estimator --ros-args --params-file
config/stiffness_estimator.yaml -r grasp_force:=/grasp_load_cell/force
-r external_force:=/push_load_cell/force``. Inputs, by remapping: ``grasp_force`` and
``external_force`` (geometry_msgs/WrenchStamped, one component each) and ``imu/data``
(sensor_msgs/Imu with orientation). The rig description comes from ``rig_file``.

Forward, on every external-force sample, stamped with it: ``~/predicted_pose``
(geometry_msgs/PoseStamped: the cube relative to its reference pose) and ``~/displacement``
(geometry_msgs/TwistStamped holding the displacement screw [d; theta], m and rad).
Inverse, on IMU samples at up to ``inverse_rate``: ``~/inferred_external_force`` and
``~/contact_wrench/<fingertip>`` (WrenchStamped, object frame, moments about the cube's centre),
``~/measured_rotation`` and ``~/residual`` (Vector3Stamped: the turn since the reference, and
it less the predicted turn, rad). Reliable and transient-local: ``~/grasp_stiffness``
(std_msgs/Float64MultiArray, 6x6, rows the wrench, columns the displacement screw),
``~/condition`` (std_msgs/Float64: the inversion's noise amplification) and ``~/reference``
(PoseStamped: the IMU orientation captured as the reference). Service ``~/capture_reference``
(std_srvs/Trigger). Health on ``/diagnostics`` at 1 Hz. docs/ESTIMATOR.md has the details.
"""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from softgrip_ros import conversions
from softgrip_ros.errors import ConfigError
from softgrip_ros.model.estimator import (
    CONTACT_MODEL_KEYS,
    DISPLACEMENT_LABELS,
    FINGERTIP_KEYS,
    WRENCH_LABELS,
    EstimatorSettings,
    StiffnessEstimator,
    rig_with_overrides,
)
from softgrip_ros.model.rig import RigDescription, load_rig
from softgrip_ros.nodes._common import (
    LATCHED,
    RATE_WINDOW,
    Declarer,
    DiagnosticsGate,
    run_node,
)
from softgrip_ros.resources import config_file

AXES = ('x', 'y', 'z')
SETTING_NAMES = ('stale_timeout', 'stiffness_tolerance', 'min_grasp', 'max_condition',
                 'auto_reference', 'steady_time', 'steady_tolerance', 'reference_max_external',
                 'reference_rearm')
INPUTS = ('grasp_force', 'external_force', 'imu')
#: The IMU queue is drained once an inverse period, but at most this often (s).
IMU_DRAIN_MIN_PERIOD = 0.002
#: Its depth holds this many drain periods of a 1 kHz IMU.
IMU_DRAIN_MARGIN = 5.0


class StiffnessEstimatorNode(Node):
    """The estimator; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('stiffness_estimator', **kwargs)
        d = Declarer(self)
        rig_file = d.string('rig_file', '', 'rig description (empty: the installed '
                            'config/rig.yaml)', read_only=True)
        self.rig_file = rig_file or str(config_file('rig.yaml'))
        base_rig = load_rig(self.rig_file)  # a bad file: one line, no node
        self._declare_parameters(d, base_rig)
        self.base_rig = base_rig
        rig = self._rig_from(self._model_values())  # bad overrides: one line, no node
        self.core = StiffnessEstimator(rig, self._settings_from(self._p))
        p = self._p
        self._axes = (AXES.index(p['grasp_axis']), AXES.index(p['external_axis']))
        self._signs = (float(p['grasp_sign']), float(p['external_sign']))
        self._now = self._clock_ns()
        self._inverse_period_ns = int(1e9 / p['inverse_rate'])
        self._last_inverse_ns = 0

        frame, reference_frame = p['frame_id'], p['reference_frame_id']
        sensor = qos_profile_sensor_data
        self._pose_pub = self.create_publisher(PoseStamped, '~/predicted_pose', sensor)
        self._screw_pub = self.create_publisher(TwistStamped, '~/displacement', sensor)
        self._force_pub = self.create_publisher(WrenchStamped, '~/inferred_external_force',
                                                sensor)
        self._contact_pubs = [self.create_publisher(WrenchStamped, f'~/contact_wrench/{name}',
                                                    sensor)
                              for name in self.core.fingertip_names]
        self._rotation_pub = self.create_publisher(Vector3Stamped, '~/measured_rotation', sensor)
        self._residual_pub = self.create_publisher(Vector3Stamped, '~/residual', sensor)
        self._stiffness_pub = self.create_publisher(Float64MultiArray,
                                                    '~/grasp_stiffness', LATCHED)
        self._condition_pub = self.create_publisher(Float64, '~/condition', LATCHED)
        self._reference_pub = self.create_publisher(PoseStamped, '~/reference', LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))
        # The streams go out as CDR bytes packed here (conversions.StampedDoubles): rclpy's
        # own conversion of a message costs more than the model's whole update.
        self._pose_out = conversions.StampedDoubles(reference_frame, 7)
        self._screw_out = conversions.StampedDoubles(reference_frame, 6)
        self._wrench_out = conversions.StampedDoubles(frame, 6)
        self._vector_out = conversions.StampedDoubles(reference_frame, 3)

        self._lock = threading.Lock()
        self.received = dict.fromkeys(INPUTS, 0)
        self.published = {'predicted_pose': 0, 'inferred_external_force': 0}
        self._arrived: dict[str, float | None] = dict.fromkeys(INPUTS)
        # Arrival less stamp of each input's latest sample: its transport and stamping delay.
        self._delay_ns: dict[str, int | None] = dict.fromkeys(INPUTS)
        self._window = (time.monotonic(), dict(self.received))
        self.rates = dict.fromkeys(INPUTS, 0.0)
        self._withheld_reported = dict(self.core.withheld)
        self.internal_errors = 0
        self._internal_reported = 0
        self._last_internal_error = ''
        self._published_build = None

        # Taken raw, as CDR bytes, for the same reason: only the stamp and a few numbers of
        # each message are used (conversions.decode_stamped_doubles).
        self._on_grasp = self._taker('grasp_force', 'grasp force update', self._grasp_update)
        self._on_external = self._taker('external_force', 'forward update', self.forward)
        self._on_imu = self._taker('imu', 'inverse update', self.inverse)
        # Without rclpy's default QoS-event handlers: nothing to report per input that its rate
        # in diagnostics does not show already (a QoS mismatch reads as a rate of 0).
        for kind, name, callback in ((WrenchStamped, 'grasp_force', self._on_grasp),
                                     (WrenchStamped, 'external_force', self._on_external)):
            self.create_subscription(
                kind, name, callback, sensor, raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        # The 1 kHz IMU stream is taken in batches, once an inverse period, instead of one
        # executor dispatch per sample: those dispatches were most of this node's CPU, for
        # samples of which only one in ten starts an inverse update. The subscription is the
        # node's own (ros2 node info shows it), but kept from the executor (no callback), and
        # deep enough for a few periods. In arrival order, each sample goes through the same
        # inverse() as before: the same updates, up to one period later.
        drain_period = max(1.0 / p['inverse_rate'], IMU_DRAIN_MIN_PERIOD)
        depth = min(max(round(IMU_DRAIN_MARGIN * 1000.0 * drain_period), 50), 2000)
        self._imu_tap = self.create_subscription(
            Imu, 'imu/data', _never_called,
            QoSProfile(depth=depth, reliability=sensor.reliability, durability=sensor.durability),
            raw=True, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._subscriptions.remove(self._imu_tap)  # rclpy's list that executors take work from
        self.create_timer(drain_period, self._drain_imu)
        self.create_service(Trigger, '~/capture_reference', self._capture_service)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        # Once a second: its health is the model's, which a faster check would only cost CPU for
        # (the matrix's deadlines are the drivers' and the controllers').
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(
            f'stiffness estimator on {self.rig_file}: grasp from {self._topic("grasp_force")} '
            f'({"+" if self._signs[0] > 0 else "-"}{p["grasp_axis"]}), F1 from '
            f'{self._topic("external_force")}, orientation from {self._topic("imu/data")}; '
            f'reference {"automatic and " if p["auto_reference"] else ""}on '
            f'~/capture_reference')

    def _topic(self, name: str) -> str:
        return self.resolve_topic_name(name)

    # Parameters --------------------------------------------------------------------------------

    def _declare_parameters(self, d: Declarer, rig: RigDescription) -> None:
        fixed = {'read_only': True}
        s = EstimatorSettings()
        self._p = {
            'frame_id': d.string('frame_id', 'cube', 'frame of the inferred wrenches: the '
                                 'object frame of rig.yaml', **fixed),
            'reference_frame_id': d.string('reference_frame_id', 'cube_reference', 'frame of '
                                           'the predicted pose: the cube at its reference',
                                           **fixed),
            'grasp_axis': d.string('grasp_axis', 'x', 'component of grasp_force that is the '
                                   'grasp force', choices=AXES, **fixed),
            'grasp_sign': d.integer('grasp_sign', 1, '1, or -1 when the grasp reads negative',
                                    -1, 1, **fixed),
            'external_axis': d.string('external_axis', 'x', 'component of external_force that '
                                      'is F1', choices=AXES, **fixed),
            'external_sign': d.integer('external_sign', 1, '1, or -1 when a push along the '
                                       "rig's F1 direction reads negative", -1, 1, **fixed),
            'inverse_rate': d.number('inverse_rate', 100.0, 'most inverse updates a second, Hz '
                                     '(IMU samples between them only update the orientation)',
                                     1.0, 2000.0, **fixed),
            'stale_timeout': d.number('stale_timeout', s.stale_timeout, 'an input older than '
                                      'this (or further apart from the others) is not used, s',
                                      0.005, 10.0),
            'stiffness_tolerance': d.number('stiffness_tolerance', s.stiffness_tolerance,
                                            'grasp force change that rebuilds K_G, N', 1e-3,
                                            100.0),
            'min_grasp': d.number('min_grasp', s.min_grasp, 'less grasp force than this is no '
                                  'grasp, N', 0.01, 1000.0),
            'max_condition': d.number('max_condition', s.max_condition, 'inference withheld '
                                      'above this noise amplification', 1.0, 1e12),
            'auto_reference': d.boolean('auto_reference', s.auto_reference, 'capture the '
                                        'reference pose when the grasp force is steady'),
            'steady_time': d.number('steady_time', s.steady_time, 'the grasp force holds this '
                                    'long for an automatic capture, s', 0.05, 60.0),
            'steady_tolerance': d.number('steady_tolerance', s.steady_tolerance, '... within '
                                         'this band either side, N', 1e-3, 100.0),
            'reference_max_external': d.number('reference_max_external',
                                               s.reference_max_external, 'and |F1| below '
                                               'this, N', 1e-3, 100.0),
            'reference_rearm': d.number('reference_rearm', s.reference_rearm, 'a grasp force '
                                        'this far from the one at capture captures again, N',
                                        1e-3, 1000.0),
        }
        if self._p['grasp_sign'] == 0 or self._p['external_sign'] == 0:
            raise ConfigError(f'{self.get_name()}: parameters grasp_sign and external_sign '
                              'must be 1 or -1, not 0')
        # The model values the rig file holds, as parameters a user may change at run time.
        # Their ranges are wide on purpose: the rig validator gives the reason for a bad one.
        self._model_names: list[str] = []
        for tip, raw in zip(rig.fingertips, rig.raw['fingertips']):  # the file's order
            values = {'diameter': tip.diameter, 'thickness': tip.geometry.thickness,
                      'youngs_modulus': float(raw['youngs_modulus']),
                      'poisson_ratio': float(raw['poisson_ratio'])}
            for key in FINGERTIP_KEYS:
                name = f'fingertips.{tip.name}.{key}'
                d.number(name, values[key], f'{key} of fingertip {tip.name} (SI units)',
                         -1e12, 1e12)
                self._model_names.append(name)
        for key, value, description in (('m', rig.m, 'springs per circle'),
                                        ('n', rig.n, 'concentric circles')):
            d.integer(f'contact_model.{key}', value, f'contact model: {description}', 0, 1000)
            self._model_names.append(f'contact_model.{key}')
        d.string('contact_model.source', rig.source, 'contact model: stiffness source',
                 choices=('material', 'reference'))
        self._model_names.append('contact_model.source')
        assert set(CONTACT_MODEL_KEYS) == {n.split('.')[1] for n in self._model_names
                                           if n.startswith('contact_model.')}

    def _model_values(self, changes: dict[str, object] | None = None) -> dict[str, object]:
        values = {name: self.get_parameter(name).value for name in self._model_names}
        values.update(changes or {})
        return values

    def _rig_from(self, values: dict[str, object]) -> RigDescription:
        build = getattr(self, 'core', None) and self.core.build
        return rig_with_overrides(self.base_rig, values,
                                  f'{self.get_name()}: model parameters on {self.rig_file}',
                                  build.grasp_force if build else None)

    def _settings_from(self, values: dict[str, object]) -> EstimatorSettings:
        return EstimatorSettings(**{name: values[name] for name in SETTING_NAMES}).check()

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        # Only our own parameters are judged (rclpy has checked types, ranges, read-only).
        model = {p.name: p.value for p in params if p.name in self._model_names}
        settings = {p.name: p.value for p in params if p.name in SETTING_NAMES}
        try:
            if model:
                self._rig_from(self._model_values(model))
            if settings:
                self._settings_from({**self._p, **settings})
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        names = {p.name for p in params}
        for param in params:
            if param.name in self._p:
                self._p[param.name] = param.value
        if names & set(SETTING_NAMES):
            with self._lock:
                self.core.set_settings(self._settings_from(self._p))
        if names & set(self._model_names):
            with self._lock:
                try:
                    # Validated at the grasp force of the time; the input thread may have moved
                    # it since, and a model singular there is not adopted.
                    rig = self._rig_from(self._model_values())
                except ConfigError as exc:
                    self.internal_errors += 1
                    self._last_internal_error = f'model change not applied: {exc}'
                    self.get_logger().error(self._last_internal_error)
                    return
                self.core.set_rig(rig)
                self._publish_stiffness()
            self.get_logger().info(f'model changed ({", ".join(sorted(names))}); K_G rebuilt')

    def _clock_ns(self):
        if self.get_parameter('use_sim_time').value:
            clock = self.get_clock()
            return lambda: clock.now().nanoseconds
        return time.time_ns

    # Inputs ------------------------------------------------------------------------------------

    def _taker(self, name: str, what: str, handler):
        """Return a subscription callback that counts ``name``'s samples and runs ``handler``."""
        received, arrived = self.received, self._arrived

        lock = self._lock

        def take(data: bytes) -> None:
            received[name] += 1
            arrived[name] = time.monotonic()
            # A bug in an update must not end the node: count it, say it, and go on.
            try:
                with lock:  # against a capture or a model change from the main thread
                    handler(data)
            except Exception as exc:  # noqa: BLE001 - reported in diagnostics, node lives on
                self.internal_errors += 1
                self._last_internal_error = f'{what}: {type(exc).__name__}: {exc}'
                self.get_logger().error(self._last_internal_error, throttle_duration_sec=5.0)
        return take

    def _drain_imu(self) -> None:
        handle = self._imu_tap.handle
        for _ in range(self._imu_tap.qos_profile.depth):
            taken = handle.take_message(Imu, True)
            if taken is None:
                return
            self._on_imu(taken[0])

    def destroy_node(self) -> None:
        """Destroy the IMU subscription (kept from rclpy's list), then the node."""
        self._imu_tap.destroy()
        super().destroy_node()

    def _force(self, data: bytes, which: int) -> tuple[int, float]:
        stamp, force = conversions.decode_stamped_doubles(data, 3)
        return stamp, self._signs[which] * force[self._axes[which]]

    def _grasp_update(self, data: bytes) -> None:
        stamp, force = self._force(data, 0)
        captured = self.core.references
        now = self._now()
        self._delay_ns['grasp_force'] = now - stamp
        if self.core.on_grasp(stamp, force, now):
            self._publish_stiffness()
        if self.core.references != captured:
            self._reference_captured('automatically')

    def forward(self, data: bytes) -> None:
        """One forward update: an F1 sample (WrenchStamped, CDR) in, pose and screw out."""
        stamp, force = self._force(data, 1)
        now = self._now()
        self._delay_ns['external_force'] = now - stamp
        prediction = self.core.on_external(stamp, force, now)
        if prediction is None:
            return
        d = prediction.displacement
        self._pose_pub.publish(self._pose_out.encode(stamp, (*d[:3], *prediction.quaternion)))
        self._screw_pub.publish(self._screw_out.encode(stamp, d))
        self.published['predicted_pose'] += 1

    def inverse(self, data: bytes) -> None:
        """One IMU sample (Imu, CDR): an inverse update when one is due, else kept for later."""
        stamp, quaternion = conversions.decode_stamped_doubles(data, 4)
        if 0 <= stamp - self._last_inverse_ns < self._inverse_period_ns:
            self.core.offer_orientation(stamp, quaternion)
            return
        now = self._now()
        self._delay_ns['imu'] = now - stamp
        # Due or not, the next one is a period on: a withheld update is not retried per sample.
        self._last_inverse_ns = stamp
        inference = self.core.on_orientation(stamp, quaternion, now)
        if inference is None:
            return
        wrench = self._wrench_out.encode
        self._force_pub.publish(wrench(stamp, (*inference.force, *inference.moment)))
        for pub, contact in zip(self._contact_pubs, inference.contact_wrenches):
            pub.publish(wrench(stamp, contact))
        vector = self._vector_out.encode
        self._rotation_pub.publish(vector(stamp, inference.rotation))
        if inference.residual is not None:
            self._residual_pub.publish(vector(stamp, inference.residual))
        self.published['inferred_external_force'] += 1

    # Reference and stiffness -------------------------------------------------------------------

    def _capture_service(self, request: Trigger.Request,
                         response: Trigger.Response) -> Trigger.Response:
        # What the IMU sent since the last drain first: this thread may have been waiting
        # for a core, and the reference must be the newest orientation there is.
        self._drain_imu()
        with self._lock:
            response.success, response.message = self.core.capture_reference(self._now())
            if response.success:
                self._reference_captured('on request')
        return response

    def _reference_captured(self, how: str) -> None:
        core = self.core
        self._reference_pub.publish(conversions.StampedDoubles(self._p['frame_id'], 7).encode(
            core.reference_stamp_ns, (0.0, 0.0, 0.0, *core.reference)))
        self.get_logger().info(f'reference pose captured {how} at a grasp force of '
                               f'{core.reference_grasp:.2f} N')

    def _publish_stiffness(self) -> None:
        build = self.core.build
        if build is None or build is self._published_build:
            return
        self._published_build = build
        self._stiffness_pub.publish(conversions.labelled_matrix(
            build.matrix, f'wrench [{" ".join(WRENCH_LABELS)}] (N, N*m)',
            f'displacement [{" ".join(DISPLACEMENT_LABELS)}] (m, rad)'))
        self._condition_pub.publish(Float64(data=build.condition))

    # Diagnostics -------------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        start, counts = self._window
        if now - start >= RATE_WINDOW:   # over a whole second, however often health is checked
            span = now - start
            self.rates = {k: (self.received[k] - counts[k]) / span for k in INPUTS}
            self._window = (now, dict(self.received))
        core = self.core
        build = core.build
        stale = self._p['stale_timeout']
        values: dict[str, object] = {'rig_file': self.rig_file}
        problems: list[tuple[bytes, str]] = []
        for name in INPUTS:
            arrived = self._arrived[name]
            age = None if arrived is None else now - arrived
            values[f'{name}_rate_hz'] = round(self.rates[name], 1)
            values[f'{name}_age_s'] = 'never' if age is None else round(age, 3)
            delay = self._delay_ns[name]
            values[f'{name}_delay_ms'] = 'n/a' if delay is None else round(delay / 1e6, 2)
            if age is None or age > stale:
                problems.append((DiagnosticStatus.STALE, f'{name}: no recent samples'))
        # One copy (made in C, so the input thread cannot add a reason while it is walked).
        withheld = dict(core.withheld)
        new_withheld = {k: v - self._withheld_reported.get(k, 0)
                        for k, v in withheld.items()
                        if v > self._withheld_reported.get(k, 0)}
        self._withheld_reported = withheld
        for reason, count in sorted(new_withheld.items()):
            if reason.endswith(('not finite', 'stamped zero', 'stamped in the future')):
                problems.append((DiagnosticStatus.ERROR, f'{reason} ({count} dropped)'))
            elif reason.endswith(('stale', 'none recent')):
                problems.append((DiagnosticStatus.STALE, f'{reason} ({count} withheld)'))
            elif reason.startswith('model'):
                problems.append((DiagnosticStatus.ERROR, reason))
        if build is None:
            values['stiffness'] = 'none (no grasp yet)'
        else:
            values['stiffness_grasp_force_n'] = round(build.grasp_force, 3)
            values['condition'] = round(build.condition, 1)
            for name, depth, beyond in zip(core.fingertip_names, build.indentations,
                                           build.beyond_hertz):
                values[f'{name}_indentation_mm'] = ('n/a (fixed area)' if depth is None
                                                    else round(depth * 1e3, 3))
                values[f'{name}_hertz_valid'] = not beyond
                if beyond:
                    problems.append((DiagnosticStatus.WARN, f'{name}: indentation beyond a '
                                     "third of the fingertip's thickness (Hertz range)"))
            if build.condition > core.settings.max_condition:
                problems.append((DiagnosticStatus.WARN, f'F1 poorly observable (condition '
                                 f'{build.condition:.3g} > {core.settings.max_condition:.3g}): '
                                 'inference withheld'))
        values['reference'] = ('none' if core.reference is None else
                               f'captured at {core.reference_grasp:.2f} N')
        if core.reference is None and build is not None:
            problems.append((DiagnosticStatus.WARN, 'no reference pose yet: inference withheld'))
        values.update({'stiffness_builds': core.builds, 'references': core.references,
                       'predicted_poses': self.published['predicted_pose'],
                       'inferences': self.published['inferred_external_force'],
                       'internal_errors': self.internal_errors})
        for reason, count in sorted(withheld.items()):
            values[f'withheld: {reason}'] = count
        if self.internal_errors > self._internal_reported:
            problems.append((DiagnosticStatus.ERROR, self._last_internal_error))
        self._internal_reported = self.internal_errors
        level, text = DiagnosticStatus.OK, 'estimating'
        if problems:
            order = [DiagnosticStatus.WARN, DiagnosticStatus.STALE, DiagnosticStatus.ERROR]
            level = max((lv for lv, _ in problems), key=order.index)
            text = '; '.join(t for lv, t in problems if lv == level)
        msg = DiagnosticArray(header=conversions.header(time.time_ns(), ''))
        msg.status.append(conversions.diagnostic_status(
            f'softgrip stiffness_estimator {self.get_name()}', self.rig_file, level, text,
            values))
        self._diagnostics_pub.publish(msg)


def _never_called(_data: bytes) -> None:
    """Do nothing: no executor runs this callback (the IMU queue is drained instead)."""


def main(args: list[str] | None = None) -> None:
    """Run the estimator until interrupted."""
    run_node('stiffness_estimator', StiffnessEstimatorNode, args)


if __name__ == '__main__':
    main()

