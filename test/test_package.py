"""The package's shape: dependency lists agree, the core stays pure, tests stay isolated."""

from __future__ import annotations

import os
from pathlib import Path
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from support.package import console_scripts

ROOT = Path(__file__).resolve().parent.parent
CORE_PACKAGES = ('model', 'devices', 'control', 'sim', 'trials', 'dashboard', 'bringup')
#: Top-level modules of the ROS shell (beside cli.py): they import rclpy, the rest must not.
SHELL_MODULES = ('ros_rig', 'ros_bringup')


def rosdep_keys() -> set[str]:
    tree = ET.parse(ROOT / 'package.xml')
    tags = ('depend', 'exec_depend', 'build_depend', 'test_depend')
    return {el.text.strip() for tag in tags for el in tree.getroot().iter(tag)}


def requirement_keys() -> tuple[set[str], list[str]]:
    keys: set[str] = set()
    unpinned = []
    for line in (ROOT / 'requirements.txt').read_text().splitlines():
        spec, _, comment = line.partition('#')
        if not spec.strip():
            continue
        if not re.fullmatch(r'[A-Za-z0-9_.\-\[\]]+==[0-9][A-Za-z0-9.]*', spec.strip()):
            unpinned.append(spec.strip())
        match = re.search(r'rosdep:\s*(.*)', comment)
        if match:
            keys.update(match.group(1).split())
    return keys, unpinned


def test_requirements_pin_every_dependency_and_agree_with_package_xml():
    keys, unpinned = requirement_keys()
    assert unpinned == []
    assert keys == rosdep_keys()


def test_package_xml_is_format_3_ament_python():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'softgrip_ros'
    assert root.findtext('export/build_type') == 'ament_python'
    assert root.findtext('license') == 'Apache-2.0'


def test_every_node_module_has_an_entry_point_and_each_entry_resolves():
    scripts = console_scripts()
    assert scripts['softgrip'] == 'softgrip_ros.cli:main'
    # Modules starting with '_' are helpers the node modules share, not executables.
    node_modules = {p.stem for p in (ROOT / 'softgrip_ros/nodes').glob('*.py')
                    if not p.stem.startswith('_')}
    assert {'fake_rig', 'imu_driver'} <= node_modules
    targets = {t.split(':')[0].rsplit('.', 1)[-1] for t in scripts.values()}
    assert node_modules <= targets
    for target in scripts.values():
        module, _, func = target.partition(':')
        __import__(module)
        assert callable(getattr(sys.modules[module], func))


@pytest.mark.system   # a child process
def test_the_core_imports_no_rclpy():
    modules = []
    for package in CORE_PACKAGES + ('',):
        folder = ROOT / 'softgrip_ros' / package
        for path in sorted(folder.glob('*.py')):
            if not package and path.stem in SHELL_MODULES:
                continue
            relative = path.relative_to(ROOT).with_suffix('')
            modules.append('.'.join(relative.parts).removesuffix('.__init__'))
    modules += ['softgrip_ros.cli', 'softgrip_ros.resources']
    code = ('import sys\n' + ''.join(f'import {m}\n' for m in sorted(set(modules)))
            + 'print(sorted(m for m in sys.modules if m.split(".")[0] == "rclpy"))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == '[]'
    assert 'softgrip_ros.model.grasp' in modules


@pytest.mark.system   # a child process
def test_tests_keep_discovery_local_and_claim_a_private_domain():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    ours = int(os.environ['ROS_DOMAIN_ID'])
    assert 0 <= ours <= 101
    # A second run started now must get another domain while this one holds its claim.
    env = {k: v for k, v in os.environ.items()
           if k not in ('ROS_DOMAIN_ID', 'SOFTGRIP_TEST_DOMAIN_ID')}
    code = 'import conftest, os; print(os.environ["ROS_DOMAIN_ID"])'
    other = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                           check=True, cwd=ROOT / 'test', env=env)
    if 'SOFTGRIP_TEST_DOMAIN_ID' not in os.environ:
        assert int(other.stdout) != ours
