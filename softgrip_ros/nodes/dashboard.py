"""`ros2 run softgrip_ros dashboard`: the rig, live in a browser, with an e-stop button.

Serves http://127.0.0.1:8080 (parameters ``host`` and ``port``; ``port: 0`` takes any free
port) and plots, at ``rate`` frames a second however fast the topics run: the grasp force and
F1 against their setpoints, the motor commands, the IMU's angles, the turn measured against the
estimator's prediction, the inferred against the applied F1, the grasp stiffness matrix, each
node's /diagnostics level and the trial runner's current step. The page's e-stop button
publishes ``estop_topic`` (std_msgs/Bool, latched, as the force controllers expect); its
toggles call each controller's ``~/enable``. The page and the server are in
softgrip_ros/dashboard/ (no rclpy); this module only feeds them.

Off loopback (``host: 0.0.0.0``, say) a token is required: ``token``, or one generated at
start. The address to open, with the token, is printed on stdout only: rclpy's log also goes
to /rosout, which a trial's recorder keeps in its bag.

The first two ``controllers`` are the grasp and the push loop, in that order (their setpoints
and commands fill the plots); the page's toggles cover all of them. The topic names are the
suite's and are not remappable: the subscriptions live on a second node (below), which does
not take the command line's remappings.

Why its subscriptions are on a second node that no executor spins: the suite publishes about
4,000 messages a second, and an executor would run Python for each of them. Each stream is
instead subscribed with a queue of one, best effort, and taken by the frame timer: only the
newest message is ever converted, ``rate`` times a second. Diagnostics and trial events are
kept whole (deeper queues, drained at each frame).
"""

from __future__ import annotations

import json
import math
import re
import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import SetBool

from softgrip_ros import conversions
from softgrip_ros.dashboard.board import Board, describe_event
from softgrip_ros.dashboard.server import DashboardServer
from softgrip_ros.errors import ConfigError, SoftgripError
from softgrip_ros.model.rig import load_rig
from softgrip_ros.nodes._common import LATCHED, run_node
from softgrip_ros.nodes._parameters import Declarer
from softgrip_ros.parameters import Param
from softgrip_ros.resources import config_file

NEWEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
WHOLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
#: The trial runner's events are latched with their history: a late page still gets the step.
EVENTS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTIMATOR = '/stiffness_estimator'
EVENT_TOPIC = '/softgrip/trial/event'
METADATA_TOPIC = '/softgrip/trial/metadata'
CONTROLLER_DIAGNOSTIC = 'softgrip force_controller '
ENABLE_TIMEOUT = 5.0   # s for a controller to answer ~/enable
DRAIN = 200            # messages taken per queue per frame, at most
NODE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*')
TOPIC_NAME = re.compile(r'/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*')


def _degrees(vector: Any) -> tuple[float, float, float]:
    return math.degrees(vector.x), math.degrees(vector.y), math.degrees(vector.z)


_FIXED = {'read_only': True}
PARAMETERS = (
    Param('host', '127.0.0.1', 'address to serve on; off loopback a token is required',
          **_FIXED),
    Param('port', 8080, 'TCP port (0: any free port)', 0, 65535, **_FIXED),
    Param('token', '', 'access token off loopback (empty: one is generated)', **_FIXED),
    Param('rate', 25.0, 'frames per second sent to the page', 1.0, 60.0, **_FIXED),
    Param('window', 30.0, 's of frames kept for a page that opens late', 1.0, 600.0, **_FIXED),
    Param('stale', 0.5, 's of silence after which a series shows a gap', 0.05, 10.0, **_FIXED),
    Param('estop_topic', '/softgrip/estop', 'the e-stop topic the force controllers listen to',
          **_FIXED),
    Param('controllers', ['grasp_force_controller', 'push_force_controller'],
          'force controllers whose ~/enable the page toggles', **_FIXED),
    Param('rig_file', '', 'rig description (for the direction of F1); empty: the installed '
          'config/rig.yaml', **_FIXED),
)


class DashboardNode(Node):
    """Feeds the dashboard's board from the suite's topics and runs its controls."""

    #: run_node spins it on rclpy's default executor, not the EventsExecutor: under the
    #: EventsExecutor its teardown hung in destroy_subscription (of the tap node) until the
    #: watchdog ended it with exit 1, a cause not yet found. Its CPU is the frame timer's.
    default_executor = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('dashboard', **kwargs)
        p = Declarer(self).declare_all(PARAMETERS)
        host, port, token, rig_file = p['host'], p['port'], p['token'], p['rig_file']
        rate, window, stale = p['rate'], p['window'], p['stale']
        self.estop_topic = p['estop_topic']
        self.controllers = tuple(p['controllers'])
        self.board = Board(window=window, rate=rate, stale=stale)
        try:
            # What a user's mistake can fail, before anything else exists: never half built.
            bad = [n for n in self.controllers if not NODE_NAME.fullmatch(n)]
            if bad or not self.controllers:
                raise ConfigError(f'dashboard: controllers must be node names, got {bad or []}')
            if not TOPIC_NAME.fullmatch(self.estop_topic):
                raise ConfigError(f'dashboard: estop_topic {self.estop_topic!r} is not a topic '
                                  'name')
            rig = load_rig(rig_file or config_file('rig.yaml'))
            self._f1_direction = tuple(float(v) for v in rig.external_force.direction)
            self.server = DashboardServer(self.board, self, host=host, port=port, token=token,
                                          log=self.get_logger().info)
        except SoftgripError:
            super().destroy_node()
            raise
        self._estop_lock = threading.Lock()
        self._estop_pub = self.create_publisher(Bool, self.estop_topic, LATCHED)
        self._enable = {name: self.create_client(SetBool, f'/{name}/enable')
                        for name in self.controllers}
        self._tap = rclpy.create_node(f'{self.get_name()}_tap', context=self.context,
                                      use_global_arguments=False, enable_rosout=False,
                                      start_parameter_services=False)
        self._newest = [self._subscribe(kind, topic, NEWEST, handler) for kind, topic, handler in (
            (WrenchStamped, '/grasp_load_cell/force', self._grasp_force),
            (WrenchStamped, '/push_load_cell/force', self._push_force),
            (Imu, '/imu/data', self._imu),
            (TwistStamped, f'{ESTIMATOR}/displacement', self._predicted),
            (Vector3Stamped, f'{ESTIMATOR}/measured_rotation', self._measured),
            (WrenchStamped, f'{ESTIMATOR}/inferred_external_force', self._inferred),
        )] + [self._subscribe(JointState, f'/{name}/state', NEWEST,
                              lambda m, n=name: self._controller_state(n, m))
              for name in self.controllers]
        self._whole = [
            self._subscribe(DiagnosticArray, '/diagnostics', WHOLE, self._diagnostics),
            self._subscribe(String, EVENT_TOPIC, EVENTS, self._event),
            self._subscribe(String, METADATA_TOPIC, LATCHED, self._metadata),
            self._subscribe(Float64MultiArray, f'{ESTIMATOR}/grasp_stiffness', LATCHED,
                            self._stiffness),
        ] + [self._subscribe(String, f'/{name}/fault', LATCHED,
                             lambda m, n=name: self.board.set_controller(n, fault=m.data))
             for name in self.controllers]
        self.bad_messages = 0
        self.frames = 0
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0 / rate, self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        self.server.start()
        where = f'http://{host}:{self.server.port}/'
        self.get_logger().info(f'dashboard on {where}' + (
            '' if self.server.loopback else ': off loopback, every request needs the token '
            '(in the address printed on stdout)'))
        print(f'dashboard: open {self.server.url}', flush=True)

    def _subscribe(self, kind: type, topic: str, qos: QoSProfile, handler) -> tuple:
        subscription = self._tap.create_subscription(kind, topic, _never_called, qos)
        return subscription, handler

    # The frame timer -----------------------------------------------------------------------

    def _tick(self) -> None:
        for subscription, handler in self._newest:
            taken = self._take(subscription)
            if taken is not None:
                self._handle(handler, taken)
        for subscription, handler in self._whole:
            for _ in range(DRAIN):
                taken = self._take(subscription)
                if taken is None:
                    break
                self._handle(handler, taken)
        self.board.tick()
        self.frames += 1

    def _publish_diagnostics(self) -> None:
        s = self.server
        values = {'frames': self.frames, 'bad_messages': self.bad_messages,
                  'refused_requests': s.refused, 'port': s.port, 'token_required': bool(s.token)}
        level = DiagnosticStatus.WARN if self.bad_messages else DiagnosticStatus.OK
        text = ('serving' if not self.bad_messages
                else f'serving; {self.bad_messages} messages it could not read')
        msg = DiagnosticArray(header=conversions.header(self.get_clock().now().nanoseconds, ''))
        msg.status.append(conversions.diagnostic_status(
            f'softgrip dashboard {self.get_name()}', f'{s.host}:{s.port}', level, text, values))
        self._diagnostics_pub.publish(msg)

    @staticmethod
    def _take(subscription: Any) -> Any:
        result = subscription.handle.take_message(subscription.msg_type, False)
        return None if result is None else result[0]

    def _handle(self, handler, message: Any) -> None:
        try:
            handler(message)
        except (ValueError, IndexError, KeyError, TypeError, AttributeError):
            # A message from another publisher shaped other than ours: counted, not fatal.
            self.bad_messages += 1

    def _grasp_force(self, m: WrenchStamped) -> None:
        self.board.update({'grasp.measured': m.wrench.force.x})

    def _push_force(self, m: WrenchStamped) -> None:
        self.board.update({'push.measured': m.wrench.force.x})

    def _controller_state(self, name: str, m: JointState) -> None:
        if name not in self.controllers[:2]:
            return   # toggled from the page, but not plotted
        prefix = 'grasp' if name == self.controllers[0] else 'push'
        self.board.update({f'{prefix}.setpoint': m.position[m.name.index('setpoint')],
                           f'{prefix}.command': m.position[m.name.index('command')]})

    def _imu(self, m: Imu) -> None:
        q = m.orientation
        # Fixed-axis roll, pitch, yaw (REP 103): R = Rz(yaw) Ry(pitch) Rx(roll).
        roll, pitch, yaw = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler('xyz', degrees=True)
        self.board.update({'imu.roll': roll, 'imu.pitch': pitch, 'imu.yaw': yaw})

    def _predicted(self, m: TwistStamped) -> None:
        x, y, z = _degrees(m.twist.angular)
        self.board.update({'rotation.predicted.x': x, 'rotation.predicted.y': y,
                           'rotation.predicted.z': z})

    def _measured(self, m: Vector3Stamped) -> None:
        x, y, z = _degrees(m.vector)
        self.board.update({'rotation.measured.x': x, 'rotation.measured.y': y,
                           'rotation.measured.z': z})

    def _inferred(self, m: WrenchStamped) -> None:
        f = m.wrench.force
        dx, dy, dz = self._f1_direction
        self.board.update({'estimator.inferred': f.x * dx + f.y * dy + f.z * dz})

    def _diagnostics(self, m: DiagnosticArray) -> None:
        for status in m.status:
            level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
            self.board.set_diagnostic(status.name, level, status.message, status.hardware_id)
            if status.name.startswith(CONTROLLER_DIAGNOSTIC):
                name = status.name[len(CONTROLLER_DIAGNOSTIC):]
                if name in self.controllers:
                    values = {kv.key: kv.value for kv in status.values}
                    self.board.set_controller(name, state=values.get('state', 'unknown'),
                                              estop=values.get('estop') == 'True')

    def _event(self, m: String) -> None:
        self.board.set_state('trial', describe_event(json.loads(m.data)))

    def _metadata(self, m: String) -> None:
        self.board.set_state('protocol', str(json.loads(m.data).get('protocol', '?')))

    def _stiffness(self, m: Float64MultiArray) -> None:
        if len(m.data) == 36:
            values = list(m.data)
            self.board.set_state('stiffness', [values[6 * i:6 * i + 6] for i in range(6)])

    # The page's controls (DashboardServer calls these from its request threads) --------------

    def estop(self, engaged: bool) -> tuple[bool, str]:
        """Publish the e-stop (latched, so a controller that starts later gets it too)."""
        with self._estop_lock:   # two pages at once: the state shown is the one sent last
            self._estop_pub.publish(Bool(data=engaged))
            self.board.set_state('estop', engaged)
            listeners = self._estop_pub.get_subscription_count()
        if engaged:
            self.get_logger().warning(f'e-stop engaged from the dashboard ({listeners} '
                                      f'subscribers on {self.estop_topic})')
        if not listeners:
            return False, (f'sent on {self.estop_topic}, but nothing subscribes to it: are the '
                           'controllers running, in this ROS domain?')
        if engaged:
            return True, (f'e-stop engaged: sent to {listeners} subscribers of '
                          f'{self.estop_topic}; every running loop commands zero')
        return True, 'e-stop released: enable the controllers to drive again'

    def enable(self, controller: str, on: bool) -> tuple[bool, str]:
        """Call the controller's ~/enable and wait for its answer."""
        client = self._enable[controller]
        if not client.service_is_ready():
            return False, f'{controller} is not running (no /{controller}/enable service)'
        done = threading.Event()
        future = client.call_async(SetBool.Request(data=on))
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(ENABLE_TIMEOUT):
            future.cancel()
            return False, f'{controller} did not answer within {ENABLE_TIMEOUT:g} s'
        response = future.result()
        if response.success:
            self.board.set_controller(controller, state='running' if on else 'disabled')
        return response.success, f'{controller}: {response.message}'

    def destroy_node(self) -> None:
        """Stop serving, then release the subscriptions."""
        self.server.close()
        self._tap.destroy_node()
        super().destroy_node()


def _never_called(_message: Any) -> None:
    """Do nothing: the tap node is never spun, the frame timer takes its messages."""


def main(args: list[str] | None = None) -> None:
    """Run the dashboard until interrupted (the `dashboard` executable)."""
    run_node('dashboard', DashboardNode, args)


if __name__ == '__main__':
    main()
