"""`ros2 run softgrip_ros force_controller`: one linear motor's force loop, safe whatever happens.

One instance per motor (``-r __node:=grasp_force_controller`` or ``push_force_controller``,
with config/force_controllers.yaml). Inputs: ``force_topic`` (WrenchStamped, the ``axis``
component), ``~/setpoint`` (std_msgs/Float64, N; also the ``setpoint`` parameter),
``estop_topic`` (std_msgs/Bool, reliable), the ``~/enable`` service (std_srvs/SetBool).
Outputs: a MOTOR_COMMAND a step to the motor's driver (exactly zero and unarmed unless enabled
and every check passes, and on every way out), ``~/state`` (sensor_msgs/JointState, each value
of the step by name, N), ``~/fault`` (std_msgs/String, latched), /diagnostics. Parameters:
:data:`PARAMETERS`. The loop is control/force_pd.py, the rules around it control/rules.py, the
motor control/motor.py; docs/FORCE_CONTROL.md and docs/SAFETY.md say why it is built so.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String
from std_srvs.srv import SetBool

from softgrip_ros import conversions
from softgrip_ros.control import rules
from softgrip_ros.control.force_pd import ForceLoop, LoopState, PdLaw
from softgrip_ros.control.motor import MOTOR_PARAMETERS, Motor
from softgrip_ros.control.realtime import PRIORITY_RANGE, StealMeter, use_fifo_priority
from softgrip_ros.devices.link import LinkState
from softgrip_ros.devices.ports import resolve_port
from softgrip_ros.errors import ConfigError
from softgrip_ros.nodes._common import DIAGNOSTICS_CHECK, LATCHED, DiagnosticsGate, run_node
from softgrip_ros.nodes._companion import ExecutorThread, WaitedInputs, hand_taken_subscription
from softgrip_ros.nodes._parameters import Declarer
from softgrip_ros.parameters import Param
from softgrip_ros.threads import name_os_thread

AXES = ('x', 'y', 'z')
#: The motor's parameters (control/motor.py), these, then the loop's (control/force_pd.py).
NODE_PARAMETERS = (
    Param('force_topic', '/grasp_load_cell/force', "the load cell measuring this motor's force "
          '(WrenchStamped)', read_only=True),
    Param('axis', 'x', 'component of the force topic to control', choices=AXES,
          read_only=True),
    Param('estop_topic', '/softgrip/estop', 'e-stop (std_msgs/Bool, latched): true stops every '
          'motor', read_only=True),
    Param('rate', 500.0, 'loop rate, Hz', low=20.0, high=2000.0, read_only=True),
    Param('loop_priority', 0, 'SCHED_FIFO priority of the loop and its inputs (the whole '
          'process under ros2 run) where permitted (0: normal scheduling)', low=0,
          high=PRIORITY_RANGE[1], read_only=True),
    Param('setpoint', 0.0, 'force setpoint, N (also ~/setpoint), within [min_output, '
          'max_output]', low=-1e4, high=1e4),
    Param('setpoint_timeout', 0.0, 'a nonzero setpoint not given again (topic or parameter) '
          'for this long becomes 0 N, the loop still running: the partition policy, s (0: '
          'held until changed)', low=0.0, high=3600.0),
)
PARAMETERS: tuple[Param, ...] = (*MOTOR_PARAMETERS, *NODE_PARAMETERS, *rules.LOOP_PARAMETERS)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
SWITCH_INTERVAL = 0.0002  # s


class ForceControllerNode(Node):
    """One motor's force loop; see the module docstring."""

    #: Its own threads run its callbacks (the loop's, and an ExecutorThread's): run_node leaves
    #: it to them, and so must any host (a test, a process of several). Add it to no executor.
    spun_by_own_thread = True

    @property
    def process_priority(self) -> int:
        """SCHED_FIFO priority for this node's process under run_node: the loop's inputs'."""
        return rules.events_priority(self._p['loop_priority'])

    @property
    def commands_written(self) -> int:
        """Return how many commands went out to the motor's driver."""
        return self.motor.commands_written

    def __init__(self, **kwargs) -> None:
        super().__init__('force_controller', **kwargs)
        self._p = p = Declarer(self).declare_all(PARAMETERS)
        if reason := rules.parameter_set_refusal(p):
            raise ConfigError(f'{self.get_name()}: {reason}')
        pd, safety = rules.settings_from(p)
        self.loop = ForceLoop(PdLaw(pd), safety)
        self.arming = rules.Arming(self.loop)
        self._lock = threading.Lock()  # the loop's one owner at a time: thread or service
        self.motor = Motor(resolve_port(p['motor_port']), p, self.get_name(), self._link_state)
        self.port, self.link = self.motor.port, self.motor.link
        self.motor.device.warn = self.get_logger().warning  # a board's too-old firmware
        self._sample: tuple[float, float] | None = None
        self._received_ns = 0
        self._setpoints = rules.SetpointWatch(p['setpoint'], p['setpoint_timeout'],
                                              time.monotonic())
        self._timeouts_reported = 0
        # Set by the events thread (a setpoint, the e-stop's second path): the loop steps at once.
        self._command_fresh = False
        self._stop = threading.Event()
        self.internal_errors = 0
        self.setpoints_clamped = 0               # topic setpoints beyond the output limits
        self.period_errors = rules.Recent()      # |period - T| of timer steps, s
        self.loop_priority = 0                   # SCHED_FIFO priority in force (0: normal)
        self.latencies = rules.Recent()          # sample receipt to command written, s
        self._fault_reported = None
        self.steal = StealMeter()       # the host's, sampled with each health check
        self._state_pub = self.create_publisher(JointState, '~/state', qos_profile_sensor_data)
        self._state_msg = JointState(name=list(rules.STATE_NAMES))
        self._fault_pub = self.create_publisher(String, '~/fault', LATCHED)
        self._diagnostics_pub = DiagnosticsGate(
            self.create_publisher(DiagnosticArray, '/diagnostics', 10))
        # The loop thread takes the force path's inputs itself: it waits on the force samples,
        # the e-stop and a guard condition until the next tick or a sample, so nothing else can
        # hold a sample back. The events thread, which runs the rest, can be held up to 100 ms
        # by one service answer (docs/FORCE_CONTROL.md): behind it, samples went stale.
        self._force_tap = hand_taken_subscription(self, WrenchStamped, p['force_topic'],
                                                  qos_profile_sensor_data, raw=True)
        # The e-stop in two durabilities, so that every reliable publisher reaches the loop: the
        # loop's volatile tap matches volatile and latched ones alike (`ros2 topic pub` as typed
        # is volatile); the latched one below brings an e-stop sent before this node started.
        self._estop_tap = hand_taken_subscription(self, Bool, p['estop_topic'], RELIABLE)
        self._inputs = WaitedInputs(self, self._force_tap, self._estop_tap)
        self._axis_index = AXES.index(p['axis'])
        # The e-stop also through the executor, latched: a second path, and the one that
        # reports a publisher no e-stop subscription can match (a best-effort one).
        self.create_subscription(
            Bool, p['estop_topic'], self._on_estop, LATCHED,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._estop_mismatch))
        self.create_subscription(Float64, '~/setpoint', self._on_setpoint, RELIABLE)
        self.create_service(SetBool, '~/enable', self._on_enable,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self.create_timer(DIAGNOSTICS_CHECK, self._publish_diagnostics)
        self._publish_fault()
        self.get_logger().info(
            f'force loop on {self.port} (motor {p["motor_id"]}), force from {p["force_topic"]} '
            f'({p["axis"]}), {p["rate"]:g} Hz, disabled until ~/enable')
        self.motor.reader.start()
        # The loop shares the interpreter lock with the events thread: a hand-over every 0.2 ms,
        # not Python's 5 ms, over twice the period (process-wide, as a control process wants).
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
        self._events_thread = ExecutorThread(self, f'{self.get_name()}-events', self._stop,
                                             priority=self.process_priority,
                                             on_failure=self._events_failed)
        self._thread = threading.Thread(target=self._run, name=f'{self.get_name()}-loop',
                                        daemon=True)
        self._events_thread.start()
        self._thread.start()

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        # rclpy has refused read-only, mistyped, out-of-range and NaN values; what is left is
        # whether the set fits together (and stays within the motor's full scale).
        reason = rules.parameter_set_refusal(
            {**self._p, **{p.name: p.value for p in params if p.name in self._p}})
        return SetParametersResult(successful=not reason, reason=reason)

    def _apply(self, params: list[Parameter]) -> None:
        changed = {p.name: p.value for p in params if p.name in self._p}
        self._p.update(changed)
        if rules.LOOP_NAMES & changed.keys():
            with self._lock:
                self.loop.law.settings, self.loop.safety = rules.settings_from(self._p)
        if 'setpoint_timeout' in changed:
            self._setpoints.timeout = float(self._p['setpoint_timeout'])
        if 'setpoint' in changed:
            self._setpoints.refresh(self._p['setpoint'], time.monotonic())

    def _take_inputs(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for an input, take every one waiting; True on a sample."""
        self._inputs.wait(timeout_s)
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
        # One setpoint in force, however it came: the parameter follows the topic (a clamped
        # one as clamped); a non-finite one trips the loop now, the parameter keeping the last.
        low, high = self._p['min_output'], self._p['max_output']
        setpoint, clamped = rules.clamp_setpoint(msg.data, low, high)
        self._setpoints.refresh(setpoint, time.monotonic())
        self._command_fresh = True
        self._inputs.wake()
        if clamped:
            self.setpoints_clamped += 1
            self.get_logger().warning(
                f'setpoint {msg.data:g} N is beyond the output limits [{low:g}, {high:g}] N: '
                f'clamped to {setpoint:g} N', throttle_duration_sec=1.0)
        if math.isfinite(setpoint) and setpoint != self._p['setpoint']:
            self.set_parameters([Parameter('setpoint', value=float(setpoint))])

    def _on_estop(self, msg: Bool, wake: bool = True) -> None:
        with self._lock:
            changed = msg.data != self.loop.estop
            self.loop.set_estop(msg.data)
        if wake:  # from the events thread: the zero command goes out now, not at the next tick
            self._command_fresh = True
            self._inputs.wake()
        if msg.data and changed:  # the loop's tap and the executor both bring it: say it once
            self.get_logger().error('e-stop: motor command zero until released and re-enabled')

    def _estop_mismatch(self, info: QoSRequestedIncompatibleQoSInfo) -> None:
        # Which policy the middleware names when several fail is its own choice, so the
        # publishers themselves are asked which are best effort.
        topic = self._p['estop_topic']
        best_effort = [f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                       for i in self.get_publishers_info_by_topic(topic)
                       if i.qos_profile.reliability is ReliabilityPolicy.BEST_EFFORT]
        policy = QoSPolicyKind(info.last_policy_kind).name.lower()
        if message := rules.estop_unreachable(topic, best_effort, policy):
            self.get_logger().error(message)

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        with self._lock:
            if request.data:
                response.success, response.message = self.arming.enable(
                    self.link, self._sample is not None, self._p['force_topic'])
            else:
                self.loop.disable()
                response.success, response.message = True, 'disabled: command zero'
        self.get_logger().info(f'enable {request.data}: {response.message}')
        return response

    def _link_state(self, state: LinkState) -> None:
        if state is LinkState.DISCONNECTED and not self._stop.is_set():
            self.arming.lose_link()
            self.get_logger().error(f'motor link lost: {self.link.stats.last_error}',
                                    throttle_duration_sec=5.0)

    def _internal_error(self, exc: Exception) -> None:
        """Count a bug that escaped one of the node's threads, and trip the loop on it."""
        self.internal_errors += 1
        with self._lock:
            self.loop.trip(f'internal error: {type(exc).__name__}: {exc}')

    def _events_failed(self, exc: Exception) -> None:
        self._internal_error(exc)
        self._inputs.wake()  # no callback may stop the loop's inputs silently: zero at once

    def _run(self) -> None:
        name_os_thread()
        if refused := use_fifo_priority(self._p['loop_priority']):
            self.get_logger().warning(f'loop_priority {self._p["loop_priority"]}: {refused}; '
                                      'the loop runs at normal priority')
        self.loop_priority = 0 if refused else self._p['loop_priority']
        rules.run_loop(rules.TickSchedule(self._p['rate'], time.monotonic()), self._stop,
                       self._take_inputs, self._commanded, self._step, self._loop_failed,
                       self.period_errors.add)

    def _commanded(self) -> bool:
        commanded, self._command_fresh = self._command_fresh, False
        return commanded

    def _loop_failed(self, exc: Exception, in_step: bool) -> None:
        # Lost inputs at the shutdown are the shutdown: the loop ticks on, tripping when stale.
        if in_step or self.context.ok():
            self._internal_error(exc)
        if in_step:
            self._write(0.0, armed=False)  # a bug must still leave the motor at zero

    def _step(self, woken_by_sample: bool) -> None:
        # The inputs again, right before judging their age (not under the lock, which an
        # e-stop taken here takes): a thread that held the interpreter lock since the wait must
        # not leave the step judging an older sample.
        self._take_newest()
        # Decide and write under the lock: a disable or an e-stop that returns between the
        # two must not see the old command written after it.
        with self._lock:
            self.arming.before_step()
            setpoint = self._setpoints.current(time.monotonic())
            now_ns = time.time_ns()
            out = self.loop.step(setpoint, self._sample, now_ns * 1e-9)
            self._write(out.command, armed=out.state is LoopState.RUNNING)
        if woken_by_sample:
            self.latencies.add((time.monotonic_ns() - self._received_ns) * 1e-9)
        # One message, refilled: building a JointState costs twice what filling one does. Its
        # stamp is the time the step judged its inputs at, so a sample's age can be read off it.
        state = self._state_msg
        state.header.stamp.sec, state.header.stamp.nanosec = divmod(now_ns, 10**9)
        state.position = rules.state_values(out, setpoint, self._sample)
        self._state_pub.publish(state)
        if out.fault != self._fault_reported:
            self._publish_fault()

    def _write(self, command_n: float, armed: bool) -> None:
        if not self.motor.write(command_n, armed):
            self.arming.lose_link()  # an armed command that did not go out: stop, and say so

    def _publish_fault(self) -> None:
        fault = self._fault_reported = self.loop.fault
        # A stale trip names the host's steal before it (docs/FORCE_CONTROL.md).
        text = self.steal.annotate(fault, self.loop.safety.stale_timeout, DIAGNOSTICS_CHECK)
        self._fault_pub.publish(String(data=text))
        if fault:
            self.get_logger().error(f'force loop fault: {text}; command zero until re-enabled')

    def _publish_diagnostics(self) -> None:
        self.steal.sample()
        silent_for = self._setpoints.silent_for(time.monotonic())
        if self._setpoints.timeouts != self._timeouts_reported:
            self._timeouts_reported = self._setpoints.timeouts
            self.get_logger().warning(
                f'no setpoint for over setpoint_timeout ({self._p["setpoint_timeout"]:g} s): '
                'the setpoint became 0 N until a new one comes')
        level, text = rules.controller_health(
            self.loop, self.link, None if silent_for is None else self._setpoints.timeout)
        name = f'softgrip force_controller {self.get_name()}'
        self._diagnostics_pub.publish_if_due(((name, bytes([level]), text),),
                                             lambda: self._diagnostics(name, level, text))

    def _diagnostics(self, name: str, level: int, text: str) -> DiagnosticArray:
        sample = self._sample
        values = rules.controller_values(
            self.loop, self.motor, self.period_errors, self.loop_priority,
            time.time() - sample[0] if sample else None, self.setpoints_clamped,
            self.internal_errors)
        values['setpoint_timeouts'] = self._setpoints.timeouts
        values.update(self.steal.values())
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(name, self.port, bytes([level]), text,
                                                        values))
        return msg

    def stop_motor(self) -> None:
        """Stop the loop thread, then write a zero, unarmed command straight to the driver."""
        self._stop.set()
        self._inputs.wake()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        for _ in range(2):  # twice: one lost to a glitch still leaves the other
            self._write(0.0, armed=False)

    def destroy_node(self) -> None:
        """Zero the motor, stop the threads and close the link, then destroy the node."""
        self.stop_motor()
        self.motor.close()
        self._events_thread.close()
        self._inputs.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run one force controller until interrupted; the motor is zeroed on every way out."""
    run_node('force_controller', ForceControllerNode, args)


if __name__ == '__main__':
    main()
