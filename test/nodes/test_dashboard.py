"""The dashboard in headless Chromium, over the whole suite on the fake rig.

The suite runs as a user starts it (a process per node), the dashboard as `softgrip dashboard`,
and a short trial through `softgrip trial run` while the page is watched. Then: the page's
e-stop button zeroes the commands on the motor ptys; off loopback, a request without the token
is refused; and the PlotJuggler and Foxglove layouts name only topics and fields that the
trial's bag holds.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
import xml.etree.ElementTree as ET

import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64
import yaml

from softgrip_ros.dashboard.board import CHARTS
from softgrip_ros.nodes._common import LATCHED
from softgrip_ros.trials.bag import read_bag, typestore
from softgrip_ros.trials.suite import FakeSuite

from support.browser import chromium, page_errors
from support.suite_watch import SHORT, MotorWatch, softgrip
from support.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
NODES = ('fake_rig', 'imu_driver', 'grasp_load_cell', 'push_load_cell',
         'grasp_force_controller', 'push_force_controller', 'stiffness_estimator')
#: What the page shows, read the way a person would see it (and a test can count).
READ_PAGE = """
const charts = {};
document.querySelectorAll('.chart').forEach((c) => {
  charts[c.dataset.chart] = +c.dataset.points; });
const diagnostics = {};
document.querySelectorAll('#diagnostics tr[data-name]').forEach((r) => {
  diagnostics[r.dataset.name] = r.dataset.level; });
return {frames: window.softgrip.frames, charts: charts, steps: window.softgrip.steps,
        diagnostics: diagnostics,
        trial: document.getElementById('trial').textContent,
        protocol: document.getElementById('protocol').textContent,
        connection: document.getElementById('connection').textContent,
        stiffness: document.querySelectorAll('#stiffness td').length,
        estop: document.getElementById('estop-state').textContent,
        message: document.getElementById('control-message').textContent};
"""


class DashboardProcess:
    """`softgrip dashboard` in a process of its own; its address is read from its log."""

    def __init__(self, log: Path, *args: str) -> None:
        self.log = log
        env = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0')
        with open(log, 'w') as out:
            self.process = subprocess.Popen(
                [sys.executable, '-m', 'softgrip_ros.cli', 'dashboard', '--port', '0', *args],
                stdout=out, stderr=subprocess.STDOUT, env=env)
        self.url = ''
        found = wait_for(self._address, 60)
        assert found, f'no address logged: {log.read_text()[-2000:]}'

    def _address(self) -> bool:
        match = re.search(r'dashboard: open (\S+)', self.log.read_text())
        if match:
            self.url = match.group(1)
        return bool(match) or self.process.poll() is not None

    def stop(self) -> int | None:
        self.process.send_signal(signal.SIGINT)
        try:
            return self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return None


class Controls:
    """The test's own hands on the rig: a setpoint and the e-stop as the controllers hear it."""

    def __init__(self, context) -> None:
        self.watch = MotorWatch(context)
        node = self.watch.node
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.grasp_setpoint = node.create_publisher(Float64, '/grasp_force_controller/setpoint',
                                                    reliable)
        self.estop: list[bool] = []
        node.create_subscription(Bool, '/softgrip/estop', lambda m: self.estop.append(m.data),
                                 LATCHED)


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    """Start the suite, the dashboard and the test's own node; stop all."""
    root = tmp_path_factory.mktemp('dashboard')
    suite = FakeSuite(root / 'run', root / 'logs', nodes=NODES)
    dashboard = None
    context = rclpy.Context()
    rclpy.init(context=context)
    controls = None
    try:
        suite.start()
        dashboard = DashboardProcess(root / 'dashboard.log')
        controls = Controls(context)
        yield suite, dashboard, controls, root
    finally:
        if controls is not None:
            controls.watch.make_safe()
            controls.watch.close()
        rclpy.shutdown(context=context)
        codes = {'dashboard': dashboard.stop() if dashboard else 0, **suite.stop()}
        assert all(code == 0 for code in codes.values()), codes


@pytest.fixture(scope='module')
def browser(tmp_path_factory):
    """Give headless Chromium (skipped, or failed under CI, where it is missing)."""
    driver = chromium(tmp_path_factory.mktemp('profile'))
    yield driver
    driver.quit()


@pytest.fixture(scope='module')
def watched_trial(rig, request):
    """Run the short protocol, with the page open if there is a browser.

    Return the page's samples (empty without a browser), the bag and the page's errors: the
    layouts are checked against the bag wherever the browser is missing too.
    """
    suite, dashboard, _, root = rig
    try:
        page = request.getfixturevalue('browser')
    except pytest.skip.Exception:
        page = None
    protocol = root / 'short.yaml'
    protocol.write_text(yaml.safe_dump(SHORT))
    if page is not None:
        page.get(dashboard.url)
        assert wait_for(lambda: page.execute_script(READ_PAGE)['frames'] > 0, 30)
    out = root / 'trial'
    run = softgrip('trial', 'run', str(protocol), '--out', str(out), '--assume-fitted',
                   '--segment-seconds', '0.5')
    samples = []
    while run.poll() is None:
        if page is not None:
            samples.append(page.execute_script(READ_PAGE))
        time.sleep(0.3)
    _, stderr = run.communicate()
    assert run.returncode == 0, stderr[-3000:]
    if page is None:
        return samples, out / 'bag', []
    samples.append(page.execute_script(READ_PAGE))
    return samples, out / 'bag', page_errors(page)


def test_the_page_plots_live_data_and_follows_the_trial(browser, watched_trial):
    samples, _, errors = watched_trial
    assert errors == []
    first, last = samples[0], samples[-1]
    assert last['frames'] > first['frames'] + 50
    # Every plot got new data while the trial ran, the model's too (once the reference was
    # captured).
    for chart in CHARTS:
        assert last['charts'][chart.id] > first['charts'][chart.id], chart.id
    seen = last['steps']
    # (On a loaded machine a configuration may take a second attempt: docs/TRIALS.md.)
    assert any(re.fullmatch(r'd20_e1_g30: recording at F1 = 2 N \(attempt \d\)', s)
               for s in seen), sorted(set(seen))
    assert last['trial'] == 'trial: finished' and last['protocol'] == 'protocol short'
    assert last['connection'] == 'live'
    assert last['stiffness'] == 36
    names = {f'softgrip {n}' for n in ('fake_rig', 'imu_driver')} | {
        f'softgrip load_cell {n}' for n in ('grasp_load_cell', 'push_load_cell')} | {
        f'softgrip force_controller {n}' for n in ('grasp_force_controller',
                                                    'push_force_controller')} | {
        'softgrip stiffness_estimator stiffness_estimator', 'softgrip dashboard dashboard'}
    assert names <= set(last['diagnostics'])
    # Each node was seen at OK (a loaded machine may age one past 3 s now and then).
    for name in names:
        assert any(s['diagnostics'].get(name) == 'OK' for s in samples), name


def test_the_e_stop_button_zeroes_the_motor_commands_on_the_ptys(rig, browser, watched_trial):
    suite, _, controls, _ = rig
    watch = controls.watch
    controls.grasp_setpoint.publish(Float64(data=10.0))
    toggle = browser.find_element('css selector',
                                  'button[data-controller=grasp_force_controller]')
    assert wait_for(lambda: toggle.get_attribute('data-state') == 'disabled', 10)
    toggle.click()
    assert wait_for(lambda: toggle.get_attribute('data-state') == 'running', 10), \
        browser.execute_script(READ_PAGE)['message']
    # The grasp motor drives (the force on the fake rig's side of its pty).
    assert wait_for(lambda: watch.latest is not None and watch.latest.effort[0] > 2.0, 10)

    browser.find_element('id', 'estop').click()
    assert wait_for(lambda: controls.estop[-1:] == [True], 5)
    assert wait_for(lambda: watch.commands.get('grasp_force_controller') == 0.0, 5)
    # What reaches the pty is zero: the motor's force decays to nothing (its electrical lag).
    assert wait_for(lambda: max(abs(f) for f in watch.latest.effort) < 1e-9, 5), watch.latest
    page = browser.execute_script(READ_PAGE)
    assert page['estop'] == 'E-STOP ENGAGED'
    assert 'every running loop commands zero' in page['message'], page['message']
    # The controller reports the trip, and while engaged it refuses to be enabled again.
    assert wait_for(lambda: toggle.get_attribute('data-state') == 'fault', 10)
    assert '(e-stop)' in toggle.text
    toggle.click()
    assert wait_for(lambda: 'release it first' in browser.execute_script(READ_PAGE)['message'], 10)
    time.sleep(0.5)
    assert max(abs(f) for f in watch.latest.effort) < 1e-9

    browser.find_element('id', 'release').click()
    assert wait_for(lambda: controls.estop[-1:] == [False], 5)
    controls.grasp_setpoint.publish(Float64(data=0.0))
    assert not suite.dead()


def test_off_loopback_a_request_without_the_token_is_refused(rig, browser, tmp_path):
    dashboard = DashboardProcess(tmp_path / 'dashboard.log', '--host', '0.0.0.0')
    try:
        match = re.fullmatch(r'http://127\.0\.0\.1:(\d+)/\?token=(\S+)', dashboard.url)
        assert match, dashboard.url
        port, token = match.groups()
        # Printed on stdout, never logged: rclpy's log also goes to /rosout, and into bags.
        assert [line for line in dashboard.log.read_text().splitlines() if token in line] == [
            f'dashboard: open {dashboard.url}']
        for path in ('/', '/api/state', '/static/dashboard.js', f'/?token={token}x'):
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(f'http://127.0.0.1:{port}{path}', timeout=10)
            assert refused.value.code == 403
            assert refused.value.read().startswith(b'refused: this dashboard needs its token')
        estop = urllib.request.Request(f'http://127.0.0.1:{port}/api/estop', method='POST',
                                       data=b'{"engaged": true}',
                                       headers={'Content-Type': 'application/json',
                                                'X-Softgrip-Request': '1'})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(estop, timeout=10)
        assert refused.value.code == 403
        assert 'refused GET / from 127.0.0.1' in dashboard.log.read_text()  # (then throttled)
        # With the token (once, in the address), the browser's page is live, and the address
        # bar has lost the token.
        browser.get(dashboard.url)
        assert wait_for(lambda: browser.execute_script(READ_PAGE)['frames'] > 10, 30)
        assert browser.current_url == f'http://127.0.0.1:{port}/'
        assert page_errors(browser) == []
    finally:
        assert dashboard.stop() == 0


# The layouts ---------------------------------------------------------------------------------

def plotjuggler_curves(path: Path) -> list[str]:
    """Return the curve names of a PlotJuggler layout."""
    root = ET.parse(path).getroot()
    assert root.tag == 'root' and root.find('tabbed_widget') is not None
    plugin = root.find("Plugins/plugin[@ID='DataLoad ROS2 bags']")
    assert plugin is not None
    return [curve.get('name') for curve in root.iter('curve')]


def foxglove_paths(path: Path) -> list[tuple[str, str, bool]]:
    """Return every message path and topic a Foxglove layout names: label, by stamp or not."""
    layout = json.loads(path.read_text())
    assert set(layout) >= {'configById', 'layout'}
    panels = layout['configById']

    def leaves(node) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node['first']) + leaves(node['second'])
    assert sorted(leaves(layout['layout'])) == sorted(panels)
    paths = []
    for config in panels.values():
        paths += [(p['value'], p.get('label', ''), p.get('timestampMethod') == 'headerStamp')
                  for p in config.get('paths', [])]
        paths += [(config[k], '', False) for k in ('topicPath', 'topicToRender', 'path')
                  if k in config]
    return paths


def resolve(message, fields: list[str]) -> object:
    """Follow field names (and ``name[i]`` indices) into a deserialized message."""
    value = message
    for field in fields:
        match = re.fullmatch(r'(\w+)(?:\[(\d+)\])?', field)
        assert match, field
        value = getattr(value, match.group(1))
        if match.group(2) is not None:
            value = value[int(match.group(2))]
    return value


def test_the_layouts_name_only_topics_and_fields_in_a_trial_bag(watched_trial):
    _, bag, _ = watched_trial
    store, reader = typestore(), read_bag(bag)
    messages = {}
    try:   # the first message of each topic, as rosbags deserializes it
        for connection in reader.connections:
            first = next(reader.messages([connection]), None)
            if first is not None:
                messages[connection.topic] = store.deserialize_cdr(first[2], connection.msgtype)
    finally:
        reader.close()
    curves = plotjuggler_curves(REPO / 'config/plotjuggler/softgrip.xml')
    assert len(curves) >= 15
    for curve in curves:
        topic = max((t for t in messages if curve.startswith(t + '/')), key=len, default=None)
        assert topic, f'PlotJuggler curve {curve}: no such topic in the bag'
        message, rest = messages[topic], curve[len(topic) + 1:].split('/')
        if message.__msgtype__ == 'sensor_msgs/msg/JointState' and len(rest) == 2:
            # PlotJuggler names JointState series /topic/<joint name>/position|velocity|effort.
            assert rest[0] in message.name and rest[1] in ('position', 'velocity', 'effort'), curve
        elif rest[-1] in ('roll', 'pitch', 'yaw'):
            # ... and adds roll, pitch and yaw (rad) beside a quaternion.
            quaternion = resolve(message, rest[:-1])
            assert quaternion.__msgtype__ == 'geometry_msgs/msg/Quaternion', curve
        else:
            assert isinstance(resolve(message, rest), (int, float)), curve
    paths = foxglove_paths(REPO / 'config/foxglove/softgrip.json')
    assert len(paths) >= 15
    for path, label, stamped in paths:
        topic, _, rest = path.partition('.')
        assert topic in messages, f'Foxglove path {path}: no such topic in the bag'
        if not rest:
            continue
        message = messages[topic]
        assert isinstance(resolve(message, rest.split('.')), (int, float)), path
        index = re.fullmatch(r'position\[(\d+)\]', rest)
        if message.__msgtype__ == 'sensor_msgs/msg/JointState' and index:
            # A JointState entry is picked by index: its label must end in that entry's name.
            assert label.split()[-1] == message.name[int(index.group(1))], (path, label)
        if stamped:
            assert hasattr(message, 'header'), f'{path}: read by header stamp, but has none'
