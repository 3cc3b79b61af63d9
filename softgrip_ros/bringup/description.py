"""The one description of the suite: which nodes, their names, params files and remappings.

Everything that starts the suite reads it: the fake-rig suite that trials and tests start
(:mod:`softgrip_ros.trials.suite`), ``softgrip up`` (:mod:`softgrip_ros.bringup.supervisor`)
and the launch files in launch/ (:mod:`softgrip_ros.bringup.launch`). A node is a
:class:`NodeSpec`; :func:`fake_suite` and :func:`rig_suite` give the nodes in the order they
start, and :data:`STOP_ORDER` is the order they stop in: the controllers first, each zeroing
its motor while its load cell still reads, the fake rig last.

Split over two computers (docs/DEPLOYMENT.md), each node has a side: :attr:`NodeSpec.side`
and :func:`on_side` keep the boards' drivers and the whole force path (load cell, controller,
motor) on the rig's computer; :func:`discovery_refusal` says when this machine's ROS settings
cannot reach the other one.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
import sys
from typing import Any

from softgrip_ros.bringup.rig_ports import IMU, RigPorts
from softgrip_ros.errors import ConfigError, SoftgripError

#: A parameter value as a params file or a launch file holds it.
ParamValue = str | bool | int | float

FAKE_RIG = 'fake_rig'
CONTROLLERS = ('grasp_force_controller', 'push_force_controller')
ESTIMATOR = 'stiffness_estimator'
#: Every node of the suite, in the order it starts: the devices (the fake rig first, whose
#: ports the drivers open), the sensors, the estimator, and the controllers last (they start
#: disabled, and refuse ~/enable until a force sample has come).
START_ORDER = (FAKE_RIG, 'imu_driver', 'grasp_load_cell', 'push_load_cell', ESTIMATOR,
               *CONTROLLERS)
#: The order the suite stops in.
STOP_ORDER = (*CONTROLLERS, ESTIMATOR, 'imu_driver', 'grasp_load_cell', 'push_load_cell',
              FAKE_RIG)
#: What a trial needs on the fake rig unless told otherwise (the estimator is optional there).
FAKE_NODES = (FAKE_RIG, 'imu_driver', 'grasp_load_cell', 'push_load_cell', *CONTROLLERS)
RIG_NODES = ('imu_driver', 'grasp_load_cell', 'push_load_cell', ESTIMATOR, *CONTROLLERS)
#: The fake rig's SCHED_FIFO priority where permitted: below the load-cell readers (35) and
#: the force loops (40), above every normal thread, as hardware would be.
DEVICE_PRIORITY = 30
#: Topics the nodes name absolutely; a namespace goes in front of each.
GRASP_FORCE, PUSH_FORCE = '/grasp_load_cell/force', '/push_load_cell/force'
ESTOP = '/softgrip/estop'
#: Where a node may run: ``all`` is one computer; a split has the ``rig`` computer (the one
#: wired to the boards) and the ``workstation``.
SIDES = ('all', 'rig', 'workstation')
#: The values of ROS_AUTOMATIC_DISCOVERY_RANGE that rcl knows ('': unset, Jazzy's SUBNET).
DISCOVERY_RANGES = ('', 'SUBNET', 'SYSTEM_DEFAULT', 'LOCALHOST', 'OFF')


@dataclass(frozen=True)
class NodeSpec:
    """One node of the suite: how ``ros2 run`` would start it.

    ``executable`` is the console script (``setup.py``), also the module under
    ``softgrip_ros.nodes``; ``params_file`` an installed config file name or None;
    ``parameters`` what is set over the params file; ``role`` is ``rig`` (the fake rig),
    ``sensor``, ``estimator`` or ``controller``.
    """

    name: str
    executable: str
    params_file: str | None
    parameters: Mapping[str, ParamValue] = field(default_factory=dict)
    remappings: tuple[tuple[str, str], ...] = ()
    role: str = 'sensor'
    namespace: str = ''

    @property
    def drives_a_motor(self) -> bool:
        """Whether this node commands a motor (it is never restarted on its own)."""
        return self.role == 'controller'

    @property
    def side(self) -> str:
        """Return where a split suite runs this node: ``rig`` or ``workstation``.

        Every node that opens a board, and the whole force path with it, is on the rig's
        computer: a load cell's samples reach its controller within the stale timeout there,
        whatever the network does. The estimator only reads and may run anywhere; a split
        puts it on the workstation, beside the recorder and the dashboard.
        """
        return 'workstation' if self.role == 'estimator' else 'rig'

    @property
    def full_name(self) -> str:
        """Return the node's fully qualified name, ``/<namespace>/<name>``."""
        return f'{self.namespace}/{self.name}' if self.namespace else f'/{self.name}'

    def ros_arguments(self, params_path: Path | None) -> list[str]:
        """Return the ``--ros-args`` part of the command line; ``params_path`` is the file."""
        args = ['--ros-args', '-r', f'__node:={self.name}']
        if self.namespace:
            args += ['-r', f'__ns:={self.namespace}']
        if params_path is not None:
            args += ['--params-file', str(params_path)]
        for key, value in self.parameters.items():
            args += ['-p', f'{key}:={parameter_text(value)}']
        for source, target in self.remappings:
            args += ['-r', f'{source}:={target}']
        return args

    def argv(self, params_path: Path | None, python: str = sys.executable) -> list[str]:
        """Return the whole command line that runs this node with this interpreter."""
        return [python, '-m', f'softgrip_ros.nodes.{self.executable}',
                *self.ros_arguments(params_path)]


def parameter_text(value: ParamValue) -> str:
    """Return a value as ``-p name:=<text>`` reads it back: YAML, every string quoted.

    rcl reads an unquoted value by rules of its own (``1e3`` and ``nan`` as numbers, ``y`` and
    ``n`` as booleans), so a string is always single-quoted: a port or path arrives as the
    text it is.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    return "'" + value.replace("'", "''") + "'"


def _namespaced(namespace: str, topic: str) -> str:
    return f'{namespace}{topic}' if namespace else topic


def _check_namespace(namespace: str) -> str:
    if not namespace:
        return ''
    name = namespace if namespace.startswith('/') else '/' + namespace
    parts = name[1:].split('/')
    if not all(p and (p[0].isalpha() or p[0] == '_') and all(c.isalnum() or c == '_' for c in p)
               for p in parts):
        raise ConfigError(f'namespace {namespace!r}: expected names of letters, digits and _, '
                          'such as rig_a or lab/rig_a')
    return name


def _select(specs: list[NodeSpec], nodes: Iterable[str]) -> list[NodeSpec]:
    wanted = tuple(nodes)
    known = {s.name for s in specs}
    for name in wanted:
        if name not in known:
            raise SoftgripError(f'no node {name!r} in the suite (one of '
                                f'{", ".join(sorted(known))})')
    return [s for s in specs if s.name in wanted]


def _common(namespace: str, estimator_rig: str) -> dict[str, NodeSpec]:
    """Return the nodes both suites share, before the device settings go in."""
    grasp, push = _namespaced(namespace, GRASP_FORCE), _namespaced(namespace, PUSH_FORCE)
    estop = _namespaced(namespace, ESTOP)
    specs = {
        'grasp_load_cell': NodeSpec('grasp_load_cell', 'load_cell', 'load_cells.yaml'),
        'push_load_cell': NodeSpec('push_load_cell', 'load_cell', 'load_cells.yaml'),
        ESTIMATOR: NodeSpec(ESTIMATOR, 'stiffness_estimator', 'stiffness_estimator.yaml',
                            {'rig_file': estimator_rig} if estimator_rig else {},
                            (('grasp_force', grasp), ('external_force', push)),
                            role='estimator'),
        CONTROLLERS[0]: NodeSpec(CONTROLLERS[0], 'force_controller', 'force_controllers.yaml',
                                 {'force_topic': grasp, 'estop_topic': estop},
                                 role='controller'),
        CONTROLLERS[1]: NodeSpec(CONTROLLERS[1], 'force_controller', 'force_controllers.yaml',
                                 {'force_topic': push, 'estop_topic': estop},
                                 role='controller'),
    }
    return specs


def _with(spec: NodeSpec, namespace: str, **parameters: ParamValue) -> NodeSpec:
    return NodeSpec(spec.name, spec.executable, spec.params_file,
                    {**spec.parameters, **parameters}, spec.remappings, spec.role, namespace)


def _overridden(specs: list[NodeSpec],
                overrides: Mapping[str, Mapping[str, ParamValue]] | None) -> list[NodeSpec]:
    overrides = overrides or {}
    unknown = sorted(set(overrides) - {s.name for s in specs})
    if unknown:
        raise SoftgripError(f'parameters for {unknown[0]!r}, which is not in the suite')
    return [_with(s, s.namespace, **overrides.get(s.name, {})) for s in specs]


def fake_suite(run_dir: Path | str, *, rig_file: str = '', model_rig_file: str = '',
               rig_name: str = FAKE_RIG, nodes: Iterable[str] = FAKE_NODES,
               namespace: str = '',
               parameters: Mapping[str, Mapping[str, ParamValue]] | None = None
               ) -> list[NodeSpec]:
    """Return the suite on the fake rig, its ports in ``run_dir``, in start order.

    ``rig_file`` is what the fake rig simulates ('' for the installed rig.yaml);
    ``model_rig_file`` what the estimator models ('' for the same file); ``parameters`` sets
    more per node (``{'fake_rig': {'seed': 3}}``).
    """
    run = Path(run_dir)
    ns = _check_namespace(namespace)
    common = _common(ns, model_rig_file or rig_file)
    rig_params: dict[str, ParamValue] = {'run_dir': str(run), 'device_priority': DEVICE_PRIORITY}
    if rig_file:
        rig_params['rig_file'] = rig_file
    every = {
        FAKE_RIG: NodeSpec(rig_name, 'fake_rig', None, rig_params, role='rig'),
        'imu_driver': NodeSpec('imu_driver', 'imu_driver', 'imu_fake_rig.yaml',
                               {'port': str(run / 'imu'), 'calibration_file': '',
                                'calibrate_on_start': True}),
        'grasp_load_cell': _with(common['grasp_load_cell'], ns,
                                 port=str(run / 'load_cell_grasp'), calibration_file=''),
        'push_load_cell': _with(common['push_load_cell'], ns,
                                port=str(run / 'load_cell_push'), calibration_file=''),
        ESTIMATOR: common[ESTIMATOR],
        CONTROLLERS[0]: _with(common[CONTROLLERS[0]], ns, motor_port=str(run / 'motor_grasp')),
        CONTROLLERS[1]: _with(common[CONTROLLERS[1]], ns, motor_port=str(run / 'motor_push')),
    }
    specs = [_with(every[name], ns) for name in START_ORDER]
    selected = _select(specs, [rig_name if n == FAKE_RIG else n for n in nodes])
    return _overridden(selected, {rig_name if k == FAKE_RIG else k: v
                                  for k, v in (parameters or {}).items()})


def rig_suite(ports: RigPorts, *, nodes: Iterable[str] = RIG_NODES, namespace: str = '',
              parameters: Mapping[str, Mapping[str, ParamValue]] | None = None
              ) -> list[NodeSpec]:
    """Return the suite on the hardware the ports file names, in start order."""
    ns = _check_namespace(namespace)
    common = _common(ns, ports.rig_file)
    boards = ports.boards
    imu_params = dict(boards[IMU])
    if imu_params['transport'] == 'serial':
        imu_params.setdefault('protocol', 'binary')
    every = {
        'imu_driver': NodeSpec('imu_driver', 'imu_driver', 'imu.yaml', imu_params),
        'grasp_load_cell': _with(common['grasp_load_cell'], ns, **boards['load_cell_grasp']),
        'push_load_cell': _with(common['push_load_cell'], ns, **boards['load_cell_push']),
        ESTIMATOR: common[ESTIMATOR],
        CONTROLLERS[0]: _with(common[CONTROLLERS[0]], ns, **_motor(boards['motor_grasp'])),
        CONTROLLERS[1]: _with(common[CONTROLLERS[1]], ns, **_motor(boards['motor_push'])),
    }
    specs = [_with(every[name], ns) for name in START_ORDER if name in every]
    return _overridden(_select(specs, nodes), parameters)


def _motor(board: Mapping[str, Any]) -> dict[str, ParamValue]:
    return {'motor_port': board['port'], 'motor_id': board.get('motor_id', 0)}


def side_of(name: str) -> str:
    """Return the side of a split that the suite's node ``name`` runs on (as NodeSpec.side)."""
    return 'workstation' if name == ESTIMATOR else 'rig'


def on_side(specs: Iterable[NodeSpec], side: str) -> list[NodeSpec]:
    """Return the nodes of ``specs`` that run on ``side`` (one of :data:`SIDES`)."""
    if side not in SIDES:
        raise ConfigError(f'side {side!r}: expected one of {", ".join(SIDES)}')
    return [s for s in specs if side == 'all' or s.side == side]


def discovery_refusal(side: str, environ: Mapping[str, str]) -> str:
    """Return why this machine's ROS settings cannot reach the other side, or ''.

    One side of a split must find the other over the network. rcl (Jazzy) keeps to this
    machine with ``ROS_LOCALHOST_ONLY=1`` whatever else is set, and with a discovery range of
    ``LOCALHOST`` unless ``ROS_STATIC_PEERS`` names the other machine; ``OFF`` finds nobody,
    and a value rcl does not know makes it assume this machine only.
    """
    if side == 'all':
        return ''
    needs = (f'--side {side} needs the other computer: set ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET'
             ' (or ROS_STATIC_PEERS=<its address>) and the same ROS_DOMAIN_ID on both')
    if environ.get('ROS_LOCALHOST_ONLY', '').strip() == '1':
        return f'ROS_LOCALHOST_ONLY=1 keeps to this machine, whatever else is set: {needs}'
    scope = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    if scope not in DISCOVERY_RANGES:
        return (f'ROS_AUTOMATIC_DISCOVERY_RANGE={scope!r} is none of '
                f'{", ".join(r for r in DISCOVERY_RANGES if r)}, so rcl keeps to this machine: '
                f'{needs}')
    if scope == 'OFF':
        return f'ROS_AUTOMATIC_DISCOVERY_RANGE=OFF finds no other node: {needs}'
    if scope == 'LOCALHOST' and not environ.get('ROS_STATIC_PEERS', '').strip():
        return f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps to this machine: {needs}'
    return ''


def stop_order(specs: Iterable[NodeSpec]) -> list[NodeSpec]:
    """Return ``specs`` in the order they stop (controllers first, the fake rig last)."""
    def rank(spec: NodeSpec) -> tuple[int, int]:
        if spec.role == 'rig':
            return (2, 0)
        key = spec.name if spec.name in STOP_ORDER else ''
        return (0 if spec.role == 'controller' else 1,
                STOP_ORDER.index(key) if key else len(STOP_ORDER))
    return sorted(specs, key=rank)
