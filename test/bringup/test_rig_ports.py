"""The ports file: what it takes, and one line naming the key for each mistake."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from softgrip_ros.bringup.rig_ports import load_rig_ports, parse_rig_ports
from softgrip_ros.errors import ConfigError
from softgrip_ros.resources import config_file

GOOD = {
    'imu': {'transport': 'i2c', 'i2c_bus': 1, 'i2c_address': 0x68},
    'load_cell_grasp': {'port': '/dev/softgrip/load_cell_grasp'},
    'load_cell_push': {'port': '/dev/softgrip/load_cell_push', 'protocol': 'ascii'},
    'motor_grasp': {'port': '/dev/softgrip/motor_grasp'},
    'motor_push': {'port': '/dev/softgrip/motor_push', 'motor_id': 0},
}


def with_(**changes) -> dict:
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    for dotted, value in changes.items():
        board, _, key = dotted.partition('__')
        if key:
            data[board][key] = value
        elif value is None:
            del data[board]
        else:
            data[board] = value
    return data


def test_the_installed_example_is_a_valid_ports_file():
    ports = load_rig_ports(config_file('rig_ports.example.yaml'))
    assert set(ports.serial_ports()) == {'load_cell_grasp', 'load_cell_push', 'motor_grasp',
                                         'motor_push'}
    assert ports.boards['imu']['transport'] == 'i2c'


def test_calibration_files_default_to_the_params_files_and_expand_the_home():
    files = parse_rig_ports(with_()).calibration_files()
    home = str(Path.home())
    assert files == {'imu': f'{home}/.local/share/softgrip_ros/imu_calibration.yaml',
                     'load_cell_grasp': f'{home}/.local/share/softgrip_ros/grasp_load_cell.yaml',
                     'load_cell_push': f'{home}/.local/share/softgrip_ros/push_load_cell.yaml'}
    assert parse_rig_ports(with_(load_cell_grasp__calibration_file='')
                           ).calibration_files()['load_cell_grasp'] == ''


def test_a_serial_imu_is_one_of_the_serial_ports():
    ports = parse_rig_ports(with_(imu={'transport': 'serial', 'port': '/dev/softgrip/imu'}))
    assert ports.serial_ports()['imu'] == '/dev/softgrip/imu'


@pytest.mark.parametrize('changes, message', [
    ({'motor_push': None}, 'motor_push: missing'),
    ({'imu__transport': 'spi'}, 'imu.transport: must be one of i2c, serial'),
    ({'imu__port': '/dev/ttyUSB0'}, 'imu.port: does not apply to transport i2c'),
    ({'imu': {'transport': 'serial'}}, 'imu.port: missing'),
    ({'imu__i2c_address': 0x70}, 'imu.i2c_address: must be 0x68'),
    ({'load_cell_grasp__port': ''}, 'load_cell_grasp.port: must be a non-empty text'),
    ({'load_cell_grasp__baud': 9600}, 'load_cell_grasp.baud: unknown key'),
    ({'load_cell_push__protocol': 'csv'}, 'load_cell_push.protocol: must be one of'),
    ({'load_cell_push__latency': 2.0}, 'load_cell_push.latency: must be 0 to 0.5 s'),
    ({'motor_push__motor_id': 2}, 'motor_push.motor_id: must be 0 or 1'),
    ({'motor_push__port': '/dev/softgrip/motor_grasp', 'motor_push__motor_id': 1},
     'motor_push.port: /dev/softgrip/motor_grasp is also the port of motor_grasp'),
    ({'load_cell_push__port': '/dev/softgrip/load_cell_grasp'},
     'load_cell_push.port: /dev/softgrip/load_cell_grasp is also the port of load_cell_grasp'),
    ({'load_cell_push__calibration_file': '/cal/x.yaml',
      'load_cell_grasp__calibration_file': '/cal/x.yaml'},
     'load_cell_push.calibration_file: /cal/x.yaml is also the calibration file of '
     'load_cell_grasp'),
    ({'rig_file': 0}, 'rig_file: must be a file path or empty, got 0'),
])
def test_each_mistake_is_one_line_naming_the_key(changes, message):
    with pytest.raises(ConfigError) as caught:
        parse_rig_ports(with_(**changes), 'ports.yaml')
    text = str(caught.value)
    assert text.startswith('ports.yaml: ') and message in text and '\n' not in text, text


@pytest.mark.parametrize('content, message', [
    ('', 'the file is empty'),
    ('- a\n- b\n', 'the top level must be a mapping'),
    ('imu: [1\n', 'expected'),
])
def test_a_broken_file_is_one_line(tmp_path, content, message):
    path = tmp_path / 'ports.yaml'
    path.write_text(content)
    with pytest.raises(ConfigError, match=message):
        load_rig_ports(path)
    with pytest.raises(ConfigError, match='cannot read ports file'):
        load_rig_ports(tmp_path / 'missing.yaml')


def test_two_names_for_one_port_are_one_port(tmp_path):
    tty = tmp_path / 'ttyACM0'
    tty.touch()
    link = tmp_path / 'by-id-link'
    link.symlink_to(tty)
    with pytest.raises(ConfigError, match=f'{link} is also the port of load_cell_grasp'):
        parse_rig_ports(with_(load_cell_grasp__port=str(tty), load_cell_push__port=str(link)))
