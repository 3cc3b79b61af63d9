"""The launch files in launch/: each parses, and names exactly the suite description's nodes.

launch and launch_ros have no wheel here, so the files run against small stand-ins for the
four names they import, which record what the file builds. What is checked is what
`ros2 launch` would start: every node of the description, with its package, executable, name,
namespace, params file, parameters and remappings, and the file's declared arguments.
"""

from __future__ import annotations

import ast
from pathlib import Path
import sys
import types

import pytest

from softgrip_ros.bringup.description import (
    ESTIMATOR,
    FAKE_NODES,
    RIG_NODES,
    START_ORDER,
    fake_suite,
    on_side,
    rig_suite,
)
from softgrip_ros.bringup.launch import FAKE_ARGUMENTS, RIG_ARGUMENTS
from softgrip_ros.bringup.rig_ports import load_rig_ports
from softgrip_ros.devices.ports import default_run_dir
from softgrip_ros.errors import ConfigError
from softgrip_ros.resources import config_file

LAUNCH = Path(__file__).resolve().parents[2] / 'launch'


class Recorded:
    """A stand-in for one launch action: it keeps what it was built with."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class Configuration:
    """A stand-in for LaunchConfiguration: perform() reads the given arguments."""

    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context: dict) -> str:
        return context[self.name]


def stand_ins(monkeypatch) -> None:
    """Put modules named launch, launch.actions, ... in sys.modules for the file's imports."""
    names = {'launch': {'LaunchDescription': Recorded},
             'launch.actions': {'DeclareLaunchArgument': Recorded, 'OpaqueFunction': Recorded},
             'launch.substitutions': {'LaunchConfiguration': Configuration},
             'launch_ros': {}, 'launch_ros.actions': {'Node': Recorded}}
    for name, members in names.items():
        module = types.ModuleType(name)
        module.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, module)


def run_launch_file(monkeypatch, name: str, arguments: dict[str, str]):
    """Run a launch file on the stand-ins; return its declared arguments and its nodes."""
    path = LAUNCH / name
    source = path.read_text()
    tree = ast.parse(source, str(path))   # it parses as Python
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported <= {'launch', 'launch.actions', 'launch.substitutions',
                        'launch_ros.actions', 'softgrip_ros.bringup.launch'}, imported
    stand_ins(monkeypatch)
    namespace: dict = {'__name__': 'launch_file', '__file__': str(path)}
    exec(compile(tree, str(path), 'exec'), namespace)  # noqa: S102 - our own file, on stand-ins
    description = namespace['generate_launch_description']()
    actions = description.args[0]
    declared = {a.args[0]: a.kwargs.get('default_value') for a in actions
                if a.args and isinstance(a.args[0], str)}
    opaque = [a for a in actions if 'function' in a.kwargs]
    assert len(opaque) == 1
    context = {**{k: (v or '') for k, v in declared.items()}, **arguments}
    nodes = [n.kwargs for n in opaque[0].kwargs['function'](context)]
    return declared, nodes


def expected(specs) -> list[dict]:
    """Return what launch_ros's Node should be given for each spec of the description."""
    rows = []
    for spec in specs:
        parameters = [str(config_file(spec.params_file))] if spec.params_file else []
        if spec.parameters:
            parameters.append(dict(spec.parameters))
        rows.append({'package': 'softgrip_ros', 'executable': spec.executable,
                     'name': spec.name, 'namespace': spec.namespace,
                     'parameters': parameters, 'remappings': list(spec.remappings),
                     'output': 'screen'})
    return rows


@pytest.fixture
def ports_file() -> Path:
    return Path(config_file('rig_ports.example.yaml'))


@pytest.mark.parametrize('namespace', ['', 'rig_a'])
def test_rig_launch_names_exactly_the_description(monkeypatch, ports_file, namespace):
    declared, nodes = run_launch_file(monkeypatch, 'rig.launch.py',
                                      {'ports': str(ports_file), 'namespace': namespace})
    assert declared == {name: default for name, (default, _) in RIG_ARGUMENTS.items()}
    assert nodes == expected(rig_suite(load_rig_ports(ports_file), namespace=namespace))
    # Independently of the description: the whole suite but the fake rig, in start order.
    assert [n['name'] for n in nodes] == [n for n in START_ORDER if n != 'fake_rig']
    grasp = next(n for n in nodes if n['name'] == 'grasp_force_controller')
    assert grasp['parameters'][1]['motor_port'] == '/dev/softgrip/motor_grasp'
    assert grasp['parameters'][1]['force_topic'] == (
        f'/{namespace}/grasp_load_cell/force' if namespace else '/grasp_load_cell/force')


def test_fake_rig_launch_names_exactly_the_description(monkeypatch):
    declared, nodes = run_launch_file(monkeypatch, 'fake_rig.launch.py', {})
    assert declared == {name: default for name, (default, _) in FAKE_ARGUMENTS.items()}
    assert nodes == expected(fake_suite(default_run_dir(), nodes=(*FAKE_NODES, ESTIMATOR)))
    assert [n['name'] for n in nodes] == list(START_ORDER)


def test_a_launch_file_that_misses_a_node_of_the_description_fails_the_check(
        monkeypatch, ports_file, tmp_path):
    # The launch files ask the core for their nodes, so a node added to the description
    # reaches them. A file that kept a list of its own would miss it: the comparison above
    # is what catches that, shown here on a copy that leaves one node out.
    copy = tmp_path / 'rig.launch.py'
    copy.write_text((LAUNCH / 'rig.launch.py').read_text().replace(
        'for node in rig_launch_nodes(ports, namespace, side)]',
        "for node in rig_launch_nodes(ports, namespace, side) if node['name'] != "
        "'stiffness_estimator']"))
    monkeypatch.setattr(sys.modules[__name__], 'LAUNCH', tmp_path)
    _, nodes = run_launch_file(monkeypatch, 'rig.launch.py',
                               {'ports': str(ports_file), 'namespace': ''})
    assert len(nodes) == len(RIG_NODES) - 1
    assert nodes != expected(rig_suite(load_rig_ports(ports_file)))


@pytest.mark.parametrize('side', ['rig', 'workstation'])
def test_each_side_of_a_split_launches_its_own_nodes(monkeypatch, ports_file, side):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    _, nodes = run_launch_file(monkeypatch, 'rig.launch.py',
                               {'ports': str(ports_file), 'side': side})
    assert nodes == expected(on_side(rig_suite(load_rig_ports(ports_file)), side))
    _, fake = run_launch_file(monkeypatch, 'fake_rig.launch.py', {'side': side})
    names = [n['name'] for n in fake]
    assert ('stiffness_estimator' in names) == (side == 'workstation')
    assert ('fake_rig' in names) == (side == 'rig')
    # A split with discovery kept to this machine could never meet its other half.
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with pytest.raises(ConfigError, match='LOCALHOST keeps to this machine'):
        run_launch_file(monkeypatch, 'fake_rig.launch.py', {'side': side})


def test_the_rig_launch_without_a_ports_file_is_one_line(monkeypatch):
    with pytest.raises(ConfigError, match='rig.launch.py needs ports:='):
        run_launch_file(monkeypatch, 'rig.launch.py', {'ports': '', 'namespace': ''})


def test_a_bad_namespace_is_one_line(monkeypatch, ports_file):
    with pytest.raises(ConfigError, match="namespace 'rig a'"):
        run_launch_file(monkeypatch, 'rig.launch.py',
                        {'ports': str(ports_file), 'namespace': 'rig a'})


def test_setup_installs_the_launch_files_and_the_udev_rules():
    setup = (LAUNCH.parent / 'setup.py').read_text()
    assert "glob('launch/*.launch.py')" in setup and "glob('config/udev/*.rules')" in setup
    assert sorted(p.name for p in LAUNCH.glob('*.launch.py')) == ['fake_rig.launch.py',
                                                                  'rig.launch.py']
