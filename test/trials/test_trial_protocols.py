"""Trial protocols: the shipped section 4 files, the plan they make, and bad files."""

from __future__ import annotations

import pytest

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.rig import load_rig, parse_rig, safe_load_yaml
from softgrip_ros.resources import config_file
from softgrip_ros.trials.protocol import (
    find_protocol,
    installed_protocols,
    load_protocol,
    parse_protocol,
    rig_for,
    rig_yaml,
)

GOOD = {
    'protocol': 'short', 'title': 'a short one',
    'configurations': [{'name': 'a', 'fingertip': {'diameter': 0.02, 'youngs_modulus': 1e6},
                        'grasp_force': 30.0}],
    'steady': {'tolerance': 0.3, 'time': 1.0, 'timeout': 10.0},
    'external_force': {'from': 0.0, 'to': 4.0, 'step': 2.0, 'hold': 1.0, 'record': 0.4}}


def test_every_section_4_experiment_ships_and_loads():
    protocols = {name: load_protocol(path) for name, path in installed_protocols().items()}
    assert set(protocols) >= {'section_4_1', 'section_4_2', 'section_4_3', 'section_4_4'}
    p41 = protocols['section_4_1']
    assert [(c.diameter, c.youngs_modulus, c.grasp_force) for c in p41.configurations] == [
        (0.020, 1.0e6, 30.0)]
    assert p41.sweep.values() == tuple(float(f) for f in range(11))
    assert {c.diameter for c in protocols['section_4_2'].configurations} == {0.020, 0.030}
    assert {(c.diameter, c.youngs_modulus) for c in protocols['section_4_3'].configurations
            } == {(0.030, 1.0e6), (0.030, 0.3e6)}
    assert [c.grasp_force for c in protocols['section_4_4'].configurations] == [20.0, 30.0,
                                                                                40.0]


def test_the_plan_grasps_settles_references_steps_and_releases():
    plan = parse_protocol(GOOD).plan()
    assert [s.kind for s in plan] == [
        'configure', 'set_grasp', 'wait_steady', 'capture_reference',
        'set_external', 'hold', 'set_external', 'hold', 'set_external', 'hold', 'release']
    assert plan[1].value == 30.0 and plan[2].duration == 10.0
    assert [s.value for s in plan if s.kind == 'set_external'] == [0.0, 2.0, 4.0]
    assert all((s.duration, s.record) == (1.0, 0.4) for s in plan if s.kind == 'hold')


def test_protocols_are_found_by_section_name_or_file(tmp_path):
    assert find_protocol('4.1') == find_protocol('section_4_1')
    assert find_protocol('4.1').name == 'section_4_1.yaml'
    assert find_protocol(str(tmp_path / 'mine.yaml')) == tmp_path / 'mine.yaml'
    with pytest.raises(ConfigError, match="no protocol '9.9'"):
        find_protocol('9.9')


@pytest.mark.parametrize('change, message', [
    ({'configurations': []}, 'configurations: must be a non-empty list'),
    ({'steady': {'tolerance': 0.3, 'time': 2.0, 'timeout': 1.0}},
     'steady.timeout: must be longer than steady.time'),
    ({'external_force': {'from': 0.0, 'to': 10.0, 'step': 3.0, 'hold': 1.0, 'record': 0.5}},
     'external_force.step: must divide to - from'),
    ({'external_force': {'from': 0.0, 'to': 10.0, 'step': 1.0, 'hold': 1.0, 'record': 2.0}},
     'external_force.record: must be at most hold'),
    ({'external_force': {'from': 5.0, 'to': 1.0, 'step': 1.0, 'hold': 1.0, 'record': 0.5}},
     'needs 0 <= from <= to'),
    ({'extra': 1}, 'extra: unknown key'),
    ({'protocol': ''}, 'protocol: must be a non-empty name'),
])
def test_bad_protocols_are_one_line_errors(change, message):
    with pytest.raises(ConfigError, match=message.replace('(', r'\(')) as caught:
        parse_protocol({**GOOD, **change}, 'p.yaml')
    assert '\n' not in str(caught.value)


def test_a_bad_fingertip_is_named(tmp_path):
    data = {**GOOD, 'configurations': [{'name': 'a', 'fingertip': {'diameter': -0.02,
                                                                   'youngs_modulus': 1e6},
                                        'grasp_force': 30.0}]}
    with pytest.raises(ConfigError, match=r'configurations\[0\].fingertip.diameter: must be a '
                                          r'number > 0'):
        parse_protocol(data, 'p.yaml')
    file = tmp_path / 'broken.yaml'
    file.write_text('protocol: [unclosed\n')
    with pytest.raises(ConfigError, match='broken.yaml: .* at line'):
        load_protocol(file)


def test_a_configuration_makes_a_rig_file_the_fake_rig_reads():
    rig = load_rig(config_file('rig.yaml'))
    c = load_protocol(find_protocol('4.3')).configurations[1]
    adjusted = rig_for(c, rig)
    assert [t.diameter for t in adjusted.fingertips] == [0.030, 0.030]
    assert [t.geometry.fingertip.youngs_modulus for t in adjusted.fingertips] == [0.3e6] * 2
    assert adjusted.grasp_force == 30.0
    again = parse_rig(safe_load_yaml(rig_yaml(adjusted)), 'written')
    assert [(t.name, t.geometry) for t in again.fingertips] == [
        (t.name, t.geometry) for t in adjusted.fingertips]
    assert again.raw['fake_rig'] == rig.raw['fake_rig']  # the simulation's own sections kept
