"""`ros2 run softgrip_ros <exe>` works, proven without the ros2 command line.

The ros2 CLI is not installable from PyPI, so this does what `ros2 run` does: colcon-build the
package into a fresh workspace, source its setup script, find the package's prefix through the
ament index, and start ``<prefix>/lib/softgrip_ros/<exe>`` with ROS arguments appended.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest
import rclpy
import rclpy.executors

from support.package import console_scripts

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp('colcon_ws')
    colcon = shutil.which('colcon', path=str(BIN)) or shutil.which('colcon')
    assert colcon, 'colcon is not installed in the test environment'
    build = subprocess.run(
        [colcon, '--log-base', str(ws / 'log'), 'build', '--base-paths', str(ROOT),
         '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install')],
        cwd=ws, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    sourced = subprocess.run(
        ['sh', '-c', f'. "{ws}/install/setup.sh" && env -0'],
        capture_output=True, check=True, timeout=60)
    env = dict(item.split('=', 1) for item in sourced.stdout.decode().split('\0') if '=' in item)
    return ws, env


def ros2run_resolve(env: dict[str, str], package: str, exe: str) -> Path:
    """Find an executable as ros2run does: ament index prefix, then lib/<package>/<exe>."""
    code = ('from ament_index_python.packages import get_package_prefix\n'
            f'print(get_package_prefix({package!r}))')
    prefix = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, check=True).stdout.strip()
    path = Path(prefix) / 'lib' / package / exe
    assert path.is_file() and os.access(path, os.X_OK), f'{path} is not an executable'
    return path


def test_colcon_installs_every_executable_where_ros2_run_looks(workspace):
    ws, env = workspace
    for exe in console_scripts():
        path = ros2run_resolve(env, 'softgrip_ros', exe)
        assert path.is_relative_to(ws / 'install')


def test_softgrip_runs_from_the_colcon_install_with_ros_args(workspace):
    ws, env = workspace
    exe = ros2run_resolve(env, 'softgrip_ros', 'softgrip')
    ros_args = ['--ros-args', '-r', '__ns:=/rig', '-p', 'unused:=1']
    where = subprocess.run([str(exe), 'config', 'path', *ros_args], env=env,
                           capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    rig = Path(where.stdout.strip())
    # The config comes from the installed share/ folder, found through the ament index.
    assert rig == ws / 'install/softgrip_ros/share/softgrip_ros/config/rig.yaml'
    psi = subprocess.run([str(exe), 'model', 'psi', '--m', '3', '--n', '1', '--area', '1e-4',
                          '--json', *ros_args], env=env, capture_output=True, text=True,
                         timeout=60)
    assert psi.returncode == 0, psi.stderr
    assert json.loads(psi.stdout)['psi_rx'] == pytest.approx(1.0e-4 / (2.0 * 3.141592653589793))


def test_fake_rig_comes_up_on_the_ros_graph_and_stops_cleanly_on_sigint(workspace, tmp_path):
    ws, env = workspace
    exe = ros2run_resolve(env, 'softgrip_ros', 'fake_rig')
    run_dir = tmp_path / 'ports'
    process = subprocess.Popen(
        [str(exe), '--ros-args', '-r', '__node:=rig_under_test', '-p', f'run_dir:={run_dir}'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    watcher = rclpy.create_node('graph_watcher', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(watcher)
    try:
        deadline = time.monotonic() + 30
        seen = False
        while time.monotonic() < deadline and not seen:
            executor.spin_once(timeout_sec=0.2)
            seen = 'rig_under_test' in watcher.get_node_names()
            assert process.poll() is None, process.stdout.read()
        assert seen, 'fake_rig did not appear on the ROS graph'
        assert (run_dir / 'motor_grasp').is_symlink()
    finally:
        executor.shutdown()
        watcher.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
    assert process.returncode == 0, output
    assert f'motor_grasp port: {run_dir / "motor_grasp"}' in output
    assert not (run_dir / 'motor_grasp').exists()  # ports unplugged on the way out


def test_imu_driver_runs_with_an_installed_params_file_in_a_namespace(workspace):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    ws, env = workspace
    exe = ros2run_resolve(env, 'softgrip_ros', 'imu_driver')
    params = ws / 'install/softgrip_ros/share/softgrip_ros/config/imu_sim.yaml'
    assert params.is_file()
    process = subprocess.Popen(
        [str(exe), '--ros-args', '--params-file', str(params), '-r', '__ns:=/cube'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    listener = rclpy.create_node('imu_listener', context=context)
    received = []
    listener.create_subscription(Imu, '/cube/imu/data_raw', received.append,
                                 qos_profile_sensor_data)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(received) < 50:
            executor.spin_once(timeout_sec=0.1)
            assert process.poll() is None, process.stdout.read()
        # Another process, over Fast DDS: the whole namespace moved with one remap.
        assert len(received) >= 50
        assert received[-1].header.frame_id == 'imu_link'
        assert abs(received[-1].linear_acceleration.z - 9.8) < 1.0
    finally:
        executor.shutdown()
        listener.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
    assert process.returncode == 0, output
    assert 'MPU6050 over sim' in output


def test_the_dashboard_serves_its_page_from_the_colcon_install(workspace):
    import re
    import urllib.request

    ws, env = workspace
    share = ws / 'install/softgrip_ros/share/softgrip_ros/config'
    assert (share / 'plotjuggler/softgrip.xml').is_file()
    assert (share / 'foxglove/softgrip.json').is_file()
    exe = ros2run_resolve(env, 'softgrip_ros', 'dashboard')
    process = subprocess.Popen([str(exe), '--ros-args', '-p', 'port:=0'],
                               env={**env, 'RCUTILS_LOGGING_BUFFERED_STREAM': '0'},
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        seen = []
        for line in process.stdout:   # the log's lines, then the address on stdout
            seen.append(line)
            if match := re.search(r'dashboard: open (http://\S+)', line):
                break
        assert match, ''.join(seen)
        with urllib.request.urlopen(match.group(1) + 'static/dashboard.js', timeout=10) as js:
            assert b'EventSource' in js.read()
        with urllib.request.urlopen(match.group(1), timeout=10) as page:
            assert b'/static/dashboard.js' in page.read()
    finally:
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
    assert process.returncode == 0, output
