"""Every rosdep key of package.xml resolves for ROS 2 Jazzy on Ubuntu 24.04 (noble).

rosdep needs the rosdistro database, which this machine cannot download; so each key is held
to where it is defined there, as checked by hand with rosdep 0.27.0 itself against a copy of
ros/rosdistro (commit 8468e88, 2026-08-22): ``rosdep resolve <key> --os=ubuntu:noble
--rosdistro=jazzy`` for each key, with the sources list pointed at the copy. A key added to
package.xml fails here until its source is written down below, after the same check.
"""

from __future__ import annotations

from pathlib import Path
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parent.parent
JAZZY = 'jazzy/distribution.yaml'   # a ROS package released into Jazzy
PYTHON = 'rosdep/python.yaml'       # a rosdep key for a Python library
#: Key -> (where rosdistro defines it, what noble resolves it to).
KEYS = {
    'rclpy': (f'{JAZZY}: rclpy', 'apt ros-jazzy-rclpy'),
    'rcl_interfaces': (f'{JAZZY}: rcl_interfaces', 'apt ros-jazzy-rcl-interfaces'),
    'ament_index_python': (f'{JAZZY}: ament_index', 'apt ros-jazzy-ament-index-python'),
    'std_msgs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-std-msgs'),
    'sensor_msgs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-sensor-msgs'),
    'geometry_msgs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-geometry-msgs'),
    'std_srvs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-std-srvs'),
    'diagnostic_msgs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-diagnostic-msgs'),
    'nav_msgs': (f'{JAZZY}: common_interfaces', 'apt ros-jazzy-nav-msgs'),
    'python3-numpy': (PYTHON, 'apt python3-numpy'),
    'python3-scipy': (PYTHON, 'apt python3-scipy'),
    'python3-serial': (PYTHON, 'apt python3-serial'),
    'python3-smbus2': (PYTHON, 'apt python3-smbus2'),
    'python3-yaml': (PYTHON, 'apt python3-yaml'),
    # Not python3-rosbags, which rosdistro does not have: rosdep stopped at it.
    'python3-rosbags-pip': (PYTHON, 'pip rosbags'),
    'python3-matplotlib': (PYTHON, 'apt python3-matplotlib'),
    'python3-pytest': (PYTHON, 'apt python3-pytest'),
    'python3-hypothesis': (PYTHON, 'apt python3-hypothesis'),
    'python3-selenium': (PYTHON, 'apt python3-selenium'),
}


def package_keys() -> list[str]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    tags = ('depend', 'exec_depend', 'build_depend', 'test_depend', 'buildtool_depend')
    return [el.text.strip() for tag in tags for el in root.iter(tag)]


def test_every_key_of_package_xml_has_a_checked_rosdistro_source():
    keys = package_keys()
    unchecked = sorted(set(keys) - set(KEYS))
    assert unchecked == [], f'check these with rosdep for jazzy on noble, then list them: ' \
                            f'{unchecked}'
    assert sorted(set(KEYS) - set(keys)) == []   # the list holds no key the package dropped
    assert len(keys) == len(set(keys))


def test_no_key_is_one_that_rosdistro_lacks():
    assert 'python3-rosbags' not in package_keys()
    for key, (source, resolution) in KEYS.items():
        assert source.startswith((JAZZY, PYTHON)), key
        # A -pip key installs from PyPI; every other key here is an apt package on noble.
        assert resolution.startswith('pip ' if key.endswith('-pip') else 'apt '), key
