"""The suite description: nodes, order, parameters as the command line and launch read them."""

from __future__ import annotations

from pathlib import Path
import re

import pytest
import yaml

from softgrip_ros.bringup.description import (
    ESTIMATOR,
    FAKE_NODES,
    GRASP_FORCE,
    PUSH_FORCE,
    START_ORDER,
    NodeSpec,
    discovery_refusal,
    fake_suite,
    on_side,
    parameter_text,
    rig_suite,
    side_of,
    stop_order,
)
from softgrip_ros.bringup.rig_ports import BOARDS, load_rig_ports, parse_rig_ports
from softgrip_ros.errors import ConfigError, SoftgripError
from softgrip_ros.resources import config_file

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize('value', ['', 'true', '0123', '1e3', 'fake_rig:imu', "it's", '#x',
                                   '/dev/ttyUSB0', 'a b', 'y', 'nan', '@x', '*x', '!x'])
def test_a_text_parameter_reads_back_as_the_same_text(value):
    # What rcl does with `-p name:=<text>`: the text is read as YAML.
    assert yaml.safe_load(parameter_text(value)) == value


@pytest.mark.parametrize('value', [True, False, 0, 30, 0.002, -1.5])
def test_other_parameters_read_back_as_themselves(value):
    assert yaml.safe_load(parameter_text(value)) == value


def test_the_fake_suite_points_every_driver_at_the_run_directory(tmp_path):
    specs = {s.name: s for s in fake_suite(tmp_path, nodes=(*FAKE_NODES, ESTIMATOR))}
    assert list(specs) == list(START_ORDER)
    assert specs['imu_driver'].parameters['port'] == str(tmp_path / 'imu')
    assert specs['grasp_force_controller'].parameters['motor_port'] == str(
        tmp_path / 'motor_grasp')
    assert specs['fake_rig'].role == 'rig' and specs['fake_rig'].params_file is None
    assert [s.name for s in stop_order(specs.values())] == [
        'grasp_force_controller', 'push_force_controller', ESTIMATOR, 'imu_driver',
        'grasp_load_cell', 'push_load_cell', 'fake_rig']


def test_the_rig_suite_takes_every_board_from_the_ports_file():
    ports = load_rig_ports(config_file('rig_ports.example.yaml'))
    specs = {s.name: s for s in rig_suite(ports)}
    assert 'fake_rig' not in specs
    assert specs['imu_driver'].parameters['transport'] == 'i2c'
    assert specs['imu_driver'].params_file == 'imu.yaml'
    assert specs['push_load_cell'].parameters['port'] == '/dev/softgrip/load_cell_push'
    assert specs['push_force_controller'].parameters['motor_port'] == '/dev/softgrip/motor_push'
    assert all(s.drives_a_motor == (s.role == 'controller') for s in specs.values())
    assert sum(s.drives_a_motor for s in specs.values()) == 2


def test_a_namespace_reaches_the_node_and_every_topic_it_names_absolutely(tmp_path):
    specs = {s.name: s for s in fake_suite(tmp_path, namespace='lab/rig_a',
                                           nodes=(*FAKE_NODES, ESTIMATOR))}
    assert all(s.namespace == '/lab/rig_a' for s in specs.values())
    assert specs[ESTIMATOR].remappings == (
        ('grasp_force', '/lab/rig_a/grasp_load_cell/force'),
        ('external_force', '/lab/rig_a/push_load_cell/force'))
    assert specs['push_force_controller'].parameters['estop_topic'] == '/lab/rig_a/softgrip/estop'
    assert '-r' in (args := specs['imu_driver'].ros_arguments(None)) and \
        '__ns:=/lab/rig_a' in args
    with pytest.raises(ConfigError, match="namespace '1rig'"):
        fake_suite(tmp_path, namespace='1rig')


def test_the_command_line_names_the_node_its_file_and_its_settings(tmp_path):
    spec = NodeSpec('grasp_load_cell', 'load_cell', 'load_cells.yaml',
                    {'port': 'fake_rig:load_cell_grasp', 'calibration_file': ''},
                    (('a', '/b'),))
    argv = spec.argv(Path('/x/load_cells.yaml'), python='py')
    assert argv == ['py', '-m', 'softgrip_ros.nodes.load_cell', '--ros-args', '-r',
                    '__node:=grasp_load_cell', '--params-file', '/x/load_cells.yaml', '-p',
                    "port:='fake_rig:load_cell_grasp'", '-p', "calibration_file:=''", '-r',
                    'a:=/b']
    # Every text is quoted: rcl would read y, nan or 1e3 unquoted as a bool or a number.
    assert [parameter_text(t) for t in ('y', 'nan', '1e3', "it's")] == [
        "'y'", "'nan'", "'1e3'", "'it''s'"]


def test_unknown_nodes_and_parameters_for_absent_nodes_are_refused(tmp_path):
    with pytest.raises(SoftgripError, match="no node 'camera' in the suite"):
        fake_suite(tmp_path, nodes=('fake_rig', 'camera'))
    with pytest.raises(SoftgripError, match="parameters for 'stiffness_estimator'"):
        fake_suite(tmp_path, parameters={ESTIMATOR: {'rig_file': 'x'}})


def test_every_node_of_the_description_has_its_console_script():
    setup = (ROOT / 'setup.py').read_text()
    scripts = set(re.findall(r"'(\w+) = softgrip_ros\.nodes\.(\w+):main'", setup))
    for spec in fake_suite('/tmp/x', nodes=(*FAKE_NODES, ESTIMATOR)):
        assert (spec.executable, spec.executable) in scripts, spec.executable


def test_the_udev_rules_name_every_board_of_the_ports_file():
    rules = (ROOT / 'config/udev/99-softgrip.rules').read_text()
    active = [line for line in rules.splitlines() if line and not line.startswith('#')]
    links = {m for line in active for m in re.findall(r'SYMLINK\+="softgrip/(\w+)"', line)}
    assert links == set(BOARDS)
    example = parse_rig_ports(yaml.safe_load(
        config_file('rig_ports.example.yaml').read_text()))
    assert {Path(p).name for p in example.serial_ports().values()} <= links


def test_a_split_keeps_every_board_and_the_force_path_on_the_rig_and_the_estimator_off_it(
        tmp_path):
    every = fake_suite(tmp_path, nodes=(*FAKE_NODES, ESTIMATOR))
    rig = [s.name for s in on_side(every, 'rig')]
    assert rig == ['fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
                   'grasp_force_controller', 'push_force_controller']
    assert [s.name for s in on_side(every, 'workstation')] == [ESTIMATOR]
    assert on_side(every, 'all') == every
    # Each controller's force topic is published on its own side.
    for controller in on_side(every, 'rig'):
        if controller.drives_a_motor:
            topic = controller.parameters['force_topic']
            assert topic in (GRASP_FORCE, PUSH_FORCE)
            assert topic.split('/')[1] in rig
    with pytest.raises(ConfigError, match="side 'lab': expected one of all, rig, workstation"):
        on_side(every, 'lab')
    assert all(side_of(s.name) == s.side for s in every)


@pytest.mark.parametrize('environ, refused', [
    ({}, ''),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, ''),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}, 'LOCALHOST keeps to this machine'),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '192.168.1.20'}, ''),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF', 'ROS_STATIC_PEERS': '192.168.1.20'},
     'OFF finds no other node'),
    ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'subnet'}, "'subnet' is none of SUBNET"),
    ({'ROS_LOCALHOST_ONLY': '1'}, 'ROS_LOCALHOST_ONLY=1 keeps to this machine'),
    ({'ROS_LOCALHOST_ONLY': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
      'ROS_STATIC_PEERS': '192.168.1.20'}, 'whatever else is set'),
])
def test_a_side_of_a_split_needs_discovery_beyond_this_machine(environ, refused):
    reason = discovery_refusal('rig', environ)
    assert (refused in reason) if refused else reason == ''
    assert discovery_refusal('all', environ) == ''
