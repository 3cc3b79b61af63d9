"""`ros2 run softgrip_ros force_controller`: one linear motor's force loop, safe whatever happens.

One instance per motor: ``-r __node:=grasp_force_controller`` (motor 1, the grasp force, fed
by the grasp load cell) or ``push_force_controller`` (motor 2, F1). The loop
(control/force_pd.py) runs in its own thread at ``rate`` and also steps at once when a force
sample arrives, so a command follows its sample within a fraction of a period. Every step
writes one MOTOR_COMMAND to the motor driver through the device link; the command is exactly
zero, and not armed, unless the loop is enabled and every check passes.

Inputs: the load cell's ``force_topic`` (WrenchStamped, the ``axis`` component), ``~/setpoint``
(std_msgs/Float64, N, reliable; also the ``setpoint`` parameter), ``estop_topic``
(std_msgs/Bool, reliable; volatile or latched, and a latched e-stop reaches a late starter), and
the ``~/enable`` service (std_srvs/SetBool). Outputs for recording: ``~/state``
(sensor_msgs/JointState: one named entry per value, setpoint, measured, error, command, p, d,
i, feed_forward, in N) and ``~/fault`` (std_msgs/String, latched). Health on /diagnostics.
On SIGINT, SIGTERM, an uncaught exception or destruction, a zero command is written to the
driver straight through the link before the process exits; the driver firmware's own command
timeout (docs/PROTOCOL.md) covers SIGKILL.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String
from std_srvs.srv import SetBool

from softgrip_ros import conversions
from softgrip_ros.control.force_pd import ForceLoop, LoopState, PdLaw, PdSettings, SafetySettings
from softgrip_ros.control.realtime import PRIORITY_RANGE, use_fifo_priority
from softgrip_ros.devices import protocol
from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.ports import resolve_port
from softgrip_ros.devices.reader import StreamReader
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import ConfigError
from softgrip_ros.nodes._common import (
    DIAGNOSTICS_CHECK,
    LATCHED,
    Declarer,
    DiagnosticsGate,
    release_executor,
    run_node,
    spin_until,
)

AXES = ('x', 'y', 'z')
PD_KEYS = ('kp', 'kd', 'ki', 'feed_forward', 'derivative_cutoff', 'min_output', 'max_output',
           'slew_rate', 'setpoint_rate')
SAFETY_KEYS = ('stale_timeout', 'max_force')
STATE_NAMES = ['setpoint', 'measured', 'error', 'command', 'p', 'd', 'i', 'feed_forward']
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
SWITCH_INTERVAL = 0.0002  # s
#: s the acknowledgement reader waits after each read (a few hundred bytes at 500 Hz).
ACK_READ_PAUSE = 0.02


class ForceControllerNode(Node):
    """One motor's force loop; see the module docstring."""

    #: Its loop thread runs its callbacks: run_node leaves the node to it, and so must anyone
    #: hosting it (a test, a process of several nodes). Never add it to another executor.
    spun_by_own_thread = True

    @property
    def process_priority(self) -> int:
        """SCHED_FIFO priority for this node's process under run_node: one below the loop's.

        Its inputs (the events thread, the middleware's threads) stay above every normal
        thread and every load cell, while the loop thread alone holds the top priority: a tick
        never waits for a thread of its own process to block.
        """
        priority = self._p['loop_priority']
        return max(priority - 1, PRIORITY_RANGE[0]) if priority else 0

    def __init__(self, **kwargs) -> None:
        super().__init__('force_controller', **kwargs)
        self._declare_parameters()
        p = self._p
        self.loop = ForceLoop(PdLaw(self._pd_settings(p)), self._safety_settings(p))
        self._lock = threading.Lock()  # the loop's one owner at a time: thread or service
        self.port = resolve_port(p['motor_port'])
        self._sample: tuple[float, float] | None = None
        self._received_ns = 0
        self._setpoint = p['setpoint']
        # Set by the events thread's callbacks (a setpoint, the e-stop's second path), with
        # _wake_loop: the loop steps at once. Force samples and the e-stop the loop takes itself.
        self._command_fresh = False
        self._stop = threading.Event()
        self.commands_written = 0
        self.write_failures = 0
        self.acks = 0
        self.internal_errors = 0
        self.setpoints_clamped = 0               # topic setpoints beyond the output limits
        self.last_command = protocol.MotorCommand(p['motor_id'], False, 0.0,
                                                  p['command_timeout_ms'])
        self.period_errors: list[float] = []     # |period - T| of timer steps, s
        self.loop_priority = 0                   # SCHED_FIFO priority in force (0: normal)
        self.latencies: list[float] = []         # sample receipt to command written, s
        self._fault_reported = None
        self._link_lost = False

        # A short write timeout: a driver that stops reading must not stall the loop thread
        # for a second (the link then drops, and the loop trips: the motor's own timeout
        # zeroes it).
        self.link = DeviceLink(lambda: SerialPort(self.port, p['baud'], timeout=0.05,
                                                  write_timeout=0.05),
                               backoff=Backoff(initial=0.1, factor=2.0, cap=2.0),
                               on_state=self._link_state)
        # The acknowledgements are only counted: read in batches (ACK_READ_PAUSE), not woken
        # for each of the 500 a second.
        self._reader = StreamReader(self.link, protocol.BinaryParser(), self._on_acks,
                                    name=f'{self.get_name()}-acks', pause=ACK_READ_PAUSE)
        self._state_pub = self.create_publisher(JointState, '~/state', qos_profile_sensor_data)
        self._state_msg = JointState(name=STATE_NAMES)
        self._fault_pub = self.create_publisher(String, '~/fault', LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))
        # Two threads of this node's own, both real-time (the events thread one priority
        # below the loop: process_priority). The loop thread takes the force path's inputs
        # itself: it waits on a wait set of the force samples, the e-stop and a guard
        # condition, until the next tick or a sample, whichever comes first, so a command
        # follows its sample at once and nothing else can hold a sample back. The events
        # thread spins the node on rclpy's EventsExecutor (run_node leaves it to them:
        # spun_by_own_thread) for the setpoint, the enable service, the parameters and
        # diagnostics. A service answer can block that thread for up to 100 ms (rmw_fastrtps
        # waits for a new client's response reader to match, as every `ros2 param get`
        # brings one): with the samples behind it, that was a stale-data trip.
        taps = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._force_tap = self.create_subscription(
            WrenchStamped, p['force_topic'], _taken_by_the_loop, qos_profile_sensor_data,
            raw=True, event_callbacks=taps)
        # The e-stop in two durabilities, so that every reliable publisher reaches the loop: the
        # loop's volatile tap matches volatile and latched publishers alike (`ros2 topic pub`
        # as typed is volatile, and a latched subscription cannot match it); the latched one
        # below brings a latched e-stop sent before this node started.
        self._estop_tap = self.create_subscription(Bool, p['estop_topic'], _taken_by_the_loop,
                                                   RELIABLE, event_callbacks=taps)
        for tap in (self._force_tap, self._estop_tap):
            self._subscriptions.remove(tap)  # rclpy's list that executors take work from
        self._axis_index = AXES.index(p['axis'])
        self._wake_guard = _rclpy.GuardCondition(self.context.handle)
        # The e-stop also through the executor, latched: a second path, and the one that
        # reports a publisher no e-stop subscription can match (a best-effort one).
        self.create_subscription(
            Bool, p['estop_topic'], self._on_estop, LATCHED,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._estop_mismatch))
        self.create_subscription(Float64, '~/setpoint', self._on_setpoint, RELIABLE)
        group = MutuallyExclusiveCallbackGroup()
        self._enable_service = self.create_service(SetBool, '~/enable', self._on_enable,
                                                   callback_group=group)
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(DIAGNOSTICS_CHECK, self._publish_diagnostics)
        self._publish_fault()
        self.get_logger().info(
            f'force loop on {self.port} (motor {p["motor_id"]}), force from {p["force_topic"]} '
            f'({p["axis"]}), {p["rate"]:g} Hz, disabled until ~/enable')
        self._reader.start()
        # The loop thread shares the interpreter lock with the executor's: by default a thread
        # that wants it may wait 5 ms for a busy holder, over twice the loop period. Ask for a
        # hand-over every 0.2 ms instead (process-wide; a control process wants it anyway).
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self._executor = EventsExecutor(context=self.context)
        self._executor.add_node(self)
        self._events_thread = threading.Thread(target=self._spin, daemon=True,
                                               name=f'{self.get_name()}-events')
        self._thread = threading.Thread(target=self._run, name=f'{self.get_name()}-loop',
                                        daemon=True)
        self._events_thread.start()
        self._thread.start()

    # Parameters --------------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        d = Declarer(self)
        fixed = {'read_only': True}
        self._p = {
            'motor_port': d.string('motor_port', 'fake_rig:motor_grasp', "the motor driver's "
                                   "serial device; fake_rig:<name> is the fake rig's port",
                                   **fixed),
            'baud': d.integer('baud', 460800, 'serial baud rate', 9600, 4_000_000, **fixed),
            'motor_id': d.integer('motor_id', 0, 'the motor number on its driver board', 0, 255,
                                  **fixed),
            'command_timeout_ms': d.integer('command_timeout_ms', 100, 'the driver zeroes the '
                                            'motor after this long without a command, ms', 5,
                                            1000, **fixed),
            'newtons_per_unit': d.number('newtons_per_unit', 60.0, "the motor's force at full "
                                         'drive (1.0), N', 0.01, 1e4, **fixed),
            'force_topic': d.string('force_topic', '/grasp_load_cell/force', 'the load cell '
                                    "measuring this motor's force (WrenchStamped)", **fixed),
            'axis': d.string('axis', 'x', 'component of the force topic to control',
                             choices=AXES, **fixed),
            'estop_topic': d.string('estop_topic', '/softgrip/estop', 'e-stop (std_msgs/Bool, '
                                    'latched): true stops every motor', **fixed),
            'rate': d.number('rate', 500.0, 'loop rate, Hz', 20.0, 2000.0, **fixed),
            'loop_priority': d.integer('loop_priority', 0, 'SCHED_FIFO priority of the loop and '
                                       'its inputs (the whole process under ros2 run) where '
                                       'permitted (0: normal scheduling)', 0,
                                       PRIORITY_RANGE[1], **fixed),
            'setpoint': d.number('setpoint', 0.0, 'force setpoint, N (also ~/setpoint), '
                                 'within [min_output, max_output]', -1e4, 1e4),
            'kp': d.number('kp', 0.5, 'proportional gain, N per N of error', 0.0, 1e4),
            'kd': d.number('kd', 0.0, 'derivative gain on the measurement, N per N/s', 0.0,
                           1e4),
            'ki': d.number('ki', 0.0, 'integral gain, N per N*s (0: off)', 0.0, 1e4),
            'feed_forward': d.number('feed_forward', 1.0, 'setpoint feed-forward, N per N',
                                     0.0, 2.0),
            'derivative_cutoff': d.number('derivative_cutoff', 20.0, 'low-pass on the measured '
                                          'derivative, Hz', 0.1, 1e4),
            'min_output': d.number('min_output', -10.0, 'lowest actuator force, N', -1e4, 0.0),
            'max_output': d.number('max_output', 45.0, 'highest actuator force, N', 0.0, 1e4),
            'slew_rate': d.number('slew_rate', 2000.0, 'output slew limit, N/s', 1e-3, 1e7),
            'setpoint_rate': d.number('setpoint_rate', 150.0, 'setpoint ramp limit, N/s', 1e-3,
                                      1e7),
            'stale_timeout': d.number('stale_timeout', 0.05, 'force data older than this: zero '
                                      'and fault, s', 1e-3, 10.0),
            'max_force': d.number('max_force', 50.0, '|measured force| above this: zero and '
                                  'fault, N', 1e-3, 1e4),
        }
        p = self._p
        for name in PD_KEYS + SAFETY_KEYS:
            p[name] = float(p[name])
        self._pd_settings(p)
        self._safety_settings(p)
        if p['max_output'] > p['newtons_per_unit'] or -p['min_output'] > p['newtons_per_unit']:
            raise ConfigError(f'{self.get_name()}: output limits [{p["min_output"]:g}, '
                              f'{p["max_output"]:g}] N exceed the motor\'s full scale '
                              f'{p["newtons_per_unit"]:g} N (newtons_per_unit)')
        if reason := setpoint_out_of_reach(p):
            raise ConfigError(f'{self.get_name()}: {reason}')

    def _pd_settings(self, values: dict) -> PdSettings:
        try:
            return PdSettings(**{k: values[k] for k in PD_KEYS})
        except ConfigError as exc:
            raise ConfigError(f'{self.get_name()}: {exc}') from None

    def _safety_settings(self, values: dict) -> SafetySettings:
        try:
            return SafetySettings(**{k: values[k] for k in SAFETY_KEYS})
        except ConfigError as exc:
            raise ConfigError(f'{self.get_name()}: {exc}') from None

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        # rclpy has refused read-only, mistyped, out-of-range and NaN values; what is left is
        # whether the set fits together (and stays within the motor's full scale).
        proposed = dict(self._p)
        for param in params:
            if param.name in proposed:
                proposed[param.name] = (float(param.value) if param.name in PD_KEYS + SAFETY_KEYS
                                        + ('setpoint',) else param.value)
        try:
            self._pd_settings(proposed)
            self._safety_settings(proposed)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if (proposed['max_output'] > proposed['newtons_per_unit']
                or -proposed['min_output'] > proposed['newtons_per_unit']):
            return SetParametersResult(successful=False, reason='output limits exceed the '
                                       "motor's full scale (newtons_per_unit)")
        if not math.isfinite(proposed['setpoint']):
            return SetParametersResult(successful=False, reason='setpoint must be finite')
        if reason := setpoint_out_of_reach(proposed):
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        names = set()
        for param in params:
            if param.name in self._p:
                self._p[param.name] = param.value
                names.add(param.name)
        with self._lock:
            if names & set(PD_KEYS):
                self.loop.law.settings = self._pd_settings(self._p)
            if names & set(SAFETY_KEYS):
                self.loop.safety = self._safety_settings(self._p)
        if 'setpoint' in names:
            self._setpoint = float(self._p['setpoint'])

    # Inputs ------------------------------------------------------------------------------------

    def _wake_loop(self) -> None:
        self._wake_guard.trigger_guard_condition()

    def _take_inputs(self, wait_set: object, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for an input, take every one waiting; True on a sample."""
        wait_set.clear_entities()
        wait_set.add_subscription(self._force_tap.handle)
        wait_set.add_subscription(self._estop_tap.handle)
        wait_set.add_guard_condition(self._wake_guard)
        wait_set.wait(max(round(timeout_s * 1e9), 0))
        return self._take_newest()

    def _take_newest(self) -> bool:
        """Take every force sample and e-stop waiting (keeping the newest); True on a sample."""
        newest = None
        while (taken := self._force_tap.handle.take_message(WrenchStamped, True)) is not None:
            newest = taken[0]
        if newest is not None:
            stamp_ns, force = conversions.decode_stamped_doubles(newest, 3)
            self._sample = (stamp_ns * 1e-9, force[self._axis_index])
            self._received_ns = time.monotonic_ns()
        while (taken := self._estop_tap.handle.take_message(Bool, False)) is not None:
            self._on_estop(taken[0], wake=False)
            self._command_fresh = True
        return newest is not None

    def _on_setpoint(self, msg: Float64) -> None:
        # A non-finite setpoint is taken as it is: it trips the loop (and is reported) on the
        # step it wakes now, not at the next tick, and the parameter keeps the last finite
        # one. A finite one beyond the output limits is clamped to them, said, and written to
        # the parameter too, so that `param get setpoint` names the setpoint in force
        # whichever way it came.
        wanted = msg.data
        setpoint = (wanted if not math.isfinite(wanted)
                    else min(max(wanted, self._p['min_output']), self._p['max_output']))
        self._setpoint = setpoint
        self._command_fresh = True
        self._wake_loop()
        if setpoint != wanted and math.isfinite(wanted):
            self.setpoints_clamped += 1
            self.get_logger().warning(
                f'setpoint {wanted:g} N is beyond the output limits [{self._p["min_output"]:g}, '
                f'{self._p["max_output"]:g}] N: clamped to {setpoint:g} N',
                throttle_duration_sec=1.0)
        if math.isfinite(setpoint) and setpoint != self._p['setpoint']:
            self.set_parameters([Parameter('setpoint', value=float(setpoint))])

    def _on_estop(self, msg: Bool, wake: bool = True) -> None:
        with self._lock:
            changed = msg.data != self.loop.estop
            self.loop.set_estop(msg.data)
        if wake:  # from the events thread: the zero command goes out now, not at the next tick
            self._command_fresh = True
            self._wake_loop()
        if msg.data and changed:  # the loop's tap and the executor both bring it: say it once
            self.get_logger().error('e-stop: motor command zero until released and re-enabled')

    def _estop_mismatch(self, info: QoSRequestedIncompatibleQoSInfo) -> None:
        # A volatile publisher fails only this latched subscription's durability, and the
        # loop's volatile tap takes its e-stops. Which policy the middleware names when
        # several fail is its own choice, so the publishers themselves are asked: a
        # best-effort one reaches neither subscription.
        topic = self._p['estop_topic']
        unreachable = [i for i in self.get_publishers_info_by_topic(topic)
                       if i.qos_profile.reliability is ReliabilityPolicy.BEST_EFFORT]
        policy = QoSPolicyKind(info.last_policy_kind)
        if unreachable or policy not in (QoSPolicyKind.DURABILITY, QoSPolicyKind.INVALID):
            names = ', '.join(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                              for i in unreachable) or 'a publisher'
            self.get_logger().error(
                f'e-stop publisher {names} on {topic} cannot reach this controller '
                f'({"best effort" if unreachable else policy.name.lower()}): publish it '
                'reliable')

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        with self._lock:
            if not request.data:
                self.loop.disable()
                response.success, response.message = True, 'disabled: command zero'
            else:
                # Cleared before the check: a loss reported after it sets it again, and the
                # loop trips on its next step.
                self._link_lost = False
                if self.link.state is not LinkState.CONNECTED:
                    response.success = False
                    response.message = f'the motor link is down: {self.link.stats.last_error}'
                elif self._sample is None:
                    # Enabling would only trip on the first step: say why, stay disabled.
                    response.success = False
                    response.message = (f'no force sample yet on {self._p["force_topic"]}: is '
                                        'its load cell running?')
                else:
                    response.success, response.message = self.loop.enable()
        self.get_logger().info(f'enable {request.data}: {response.message}')
        return response

    def _link_state(self, state: LinkState) -> None:
        if state is LinkState.DISCONNECTED and not self._stop.is_set():
            self._link_lost = True  # tripped on the loop's next step; stays until re-enabled
            self.get_logger().error(f'motor link lost: {self.link.stats.last_error}',
                                    throttle_duration_sec=5.0)

    def _on_acks(self, frames: list[protocol.Frame], arrival_ns: int) -> None:
        self.acks += sum(isinstance(f.message, protocol.MotorAck) for f in frames)

    # The loop ----------------------------------------------------------------------------------

    def _spin(self) -> None:
        use_fifo_priority(self.process_priority)  # refused: the loop thread says so
        try:
            spin_until(self._executor, self.context, self._stop)
        except Exception as exc:  # noqa: BLE001 - no callback may stop the loop's inputs silently
            if self.context.ok() and not self._stop.is_set():
                self.internal_errors += 1
                with self._lock:
                    self.loop.trip(f'internal error: {type(exc).__name__}: {exc}')
                self._wake_loop()

    def _run(self) -> None:
        refused = use_fifo_priority(self._p['loop_priority'])
        self.loop_priority = 0 if refused else self._p['loop_priority']
        if refused:
            self.get_logger().warning(f'loop_priority {self._p["loop_priority"]}: {refused}; '
                                      'the loop runs at normal priority')
        period = 1.0 / self._p['rate']
        next_tick = time.monotonic() + period
        wait_set = _rclpy.WaitSet(2, 1, 0, 0, 0, 0, self.context.handle)
        while not self._stop.is_set():
            # Wait for the next tick; a force sample, an e-stop or a setpoint wakes a step sooner.
            try:
                woken_by_sample = self._take_inputs(wait_set, next_tick - time.monotonic())
            except Exception as exc:  # noqa: BLE001 - inputs lost; the ticks (and zeros) go on
                woken_by_sample = False
                if self.context.ok():  # not the shutdown: a bug, which trips the loop
                    self.internal_errors += 1
                    with self._lock:
                        self.loop.trip(f'internal error: {type(exc).__name__}: {exc}')
                # Shut down: until the node is destroyed (zero written) the loop ticks on its
                # last data, and trips once that is stale.
                self._stop.wait(max(next_tick - time.monotonic(), 0.0))
            if self._stop.is_set():
                break
            woken_by_command, self._command_fresh = self._command_fresh, False
            now = time.monotonic()
            timed_out = now >= next_tick
            if not (timed_out or woken_by_sample or woken_by_command):
                continue  # woken for something else (the stop): no step
            if timed_out:
                self.period_errors.append(abs(now - next_tick))
                next_tick += period
                if now - next_tick > period:
                    next_tick = now + period  # far behind: start again, do not race
            try:
                self._step(woken_by_sample)
            except Exception as exc:  # noqa: BLE001 - a bug must still leave the motor at zero
                self.internal_errors += 1
                with self._lock:
                    self.loop.trip(f'internal error: {type(exc).__name__}: {exc}')
                self._write(0.0, armed=False)
            if len(self.period_errors) > 5000:
                del self.period_errors[:2500]
            if len(self.latencies) > 5000:
                del self.latencies[:2500]

    def _step(self, woken_by_sample: bool) -> None:
        # The inputs again, right before judging the data's age (not under the lock: an
        # e-stop taken here takes it): a thread that held the interpreter lock since the wait
        # (rclpy sends a service answer with it held, for up to 100 ms) must not leave this
        # step judging a sample older than what has arrived meanwhile.
        self._take_newest()
        # Decide and write under the lock: a disable or an e-stop that returns between the
        # two must not see the old command written after it.
        with self._lock:
            if self._link_lost and self.loop.state is LoopState.RUNNING:
                self.loop.trip('motor link lost')
            out = self.loop.step(self._setpoint, self._sample, time.time())
            self._write(out.command, armed=out.state is LoopState.RUNNING)
        if woken_by_sample:
            self.latencies.append((time.monotonic_ns() - self._received_ns) * 1e-9)
        if out.terms is not None:
            t = out.terms
            values = [t.setpoint, t.measured, t.error, out.command, t.p, t.d, t.i,
                      t.feed_forward]
        else:
            sample = self._sample
            values = [self._setpoint, sample[1] if sample else math.nan, math.nan, 0.0,
                      0.0, 0.0, 0.0, 0.0]
        # One message, refilled: building a JointState costs twice what filling one does.
        state = self._state_msg
        state.header.stamp.sec, state.header.stamp.nanosec = divmod(time.time_ns(),
                                                                    1_000_000_000)
        state.position = [float(v) if math.isfinite(v) else math.nan for v in values]
        self._state_pub.publish(state)
        if out.fault != self._fault_reported:
            self._publish_fault()

    def _write(self, command_n: float, armed: bool) -> None:
        drive = command_n / self._p['newtons_per_unit']
        if not (armed and math.isfinite(drive)):
            drive, armed = 0.0, False  # nothing non-finite, and nothing unarmed, moves a motor
        drive = min(max(drive, -1.0), 1.0)
        message = protocol.MotorCommand(self._p['motor_id'], armed, drive,
                                        self._p['command_timeout_ms'])
        if self.link.write(protocol.encode(message, self.commands_written, 0)):
            self.commands_written += 1
            self.last_command = message
        else:
            self.write_failures += 1
            if armed:
                self._link_lost = True  # a command that did not go out: stop, and say so

    def _publish_fault(self) -> None:
        fault = self.loop.fault
        self._fault_reported = fault
        self._fault_pub.publish(String(data=fault))
        if fault:
            self.get_logger().error(f'force loop fault: {fault}; command zero until re-enabled')

    # Diagnostics and exit ----------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        if self.loop.state is LoopState.FAULT:
            level, text = DiagnosticStatus.ERROR, f'fault: {self.loop.fault}'
        elif self.link.state is LinkState.DISCONNECTED:
            level, text = DiagnosticStatus.ERROR, f'motor link down: {self.link.stats.last_error}'
        elif self.loop.state is LoopState.DISABLED:
            level, text = DiagnosticStatus.OK, 'disabled'
        else:
            level, text = DiagnosticStatus.OK, 'running'
        name = f'softgrip force_controller {self.get_name()}'
        self._diagnostics_pub.publish_if_due(((name, bytes(level), text),),
                                             lambda: self._diagnostics(name, level, text))

    def _diagnostics(self, name: str, level: bytes, text: str) -> DiagnosticArray:
        errors = sorted(self.period_errors[-500:])
        jitter = errors[int(0.99 * (len(errors) - 1))] if errors else 0.0
        sample = self._sample
        age = time.time() - sample[0] if sample else None
        values: dict[str, object] = {
            'state': self.loop.state.value, 'fault': self.loop.fault, 'trips': self.loop.trips,
            'estop': self.loop.estop, 'link': self.link.state.value,
            'commands_written': self.commands_written, 'write_failures': self.write_failures,
            'acks': self.acks, 'last_drive': self.last_command.drive,
            'period_error_p99_ms': round(jitter * 1e3, 3),
            'loop_priority': self.loop_priority or 'normal',
            'sample_age_s': 'never' if age is None else round(age, 3),
            'setpoints_clamped': self.setpoints_clamped,
            'internal_errors': self.internal_errors, 'last_error': self.link.stats.last_error}
        # What the driver's acknowledgements held that was dropped (bad CRC, garbage, a
        # non-finite value): counted, never used.
        values.update(self._reader.parser.stats.as_dict())
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(name, self.port, level, text, values))
        return msg

    def stop_motor(self) -> None:
        """Stop the loop thread, then write a zero, unarmed command straight to the driver."""
        self._stop.set()
        self._wake_loop()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        for _ in range(2):  # twice: one lost to a glitch still leaves the other
            self._write(0.0, armed=False)

    def destroy_node(self) -> None:
        """Zero the motor, stop the threads and close the link, then destroy the node."""
        self.stop_motor()
        self._reader.stop()
        self.link.close()
        self._executor.wake()
        if self._events_thread.is_alive():
            self._events_thread.join(timeout=2.0)
        release_executor(self._executor, self)
        for tap in (self._force_tap, self._estop_tap):  # not in rclpy's list: ours to destroy
            tap.destroy()
        self._wake_guard.destroy_when_not_in_use()
        super().destroy_node()


def _taken_by_the_loop(_message: object) -> None:
    """Never called: the loop thread takes these subscriptions' messages itself."""


def setpoint_out_of_reach(values: dict) -> str:
    """Return why ``values['setpoint']`` is outside the output limits, or '' when within.

    The loop cannot hold a force its motor is not allowed to make: a setpoint parameter beyond
    [min_output, max_output] is refused rather than left to saturate silently.
    """
    low, high, setpoint = values['min_output'], values['max_output'], values['setpoint']
    if low <= setpoint <= high:
        return ''
    return (f'setpoint {setpoint:g} N is beyond the output limits [{low:g}, {high:g}] N '
            '(min_output, max_output): the motor cannot make that force')


def main(args: list[str] | None = None) -> None:
    """Run one force controller until interrupted; the motor is zeroed on every way out."""
    run_node('force_controller', ForceControllerNode, args)


if __name__ == '__main__':
    main()
