"""config/rig.yaml: the default rig loads, and every bad key is named in one line."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.rig import load_rig, parse_rig, safe_load_yaml

RIG = Path(__file__).resolve().parents[2] / 'config/rig.yaml'


@pytest.fixture
def raw():
    return safe_load_yaml(RIG.read_text())


def test_the_default_rig_is_the_papers_set_up():
    rig = load_rig(RIG)
    assert rig.edge_length == 0.1
    assert [t.name for t in rig.fingertips] == ['moving', 'fixed']
    assert all(t.diameter == pytest.approx(0.020) for t in rig.fingertips)
    assert rig.fingertips[0].geometry.fingertip.youngs_modulus == 1.0e6
    assert rig.grasp_force == 30.0
    assert (rig.m, rig.n, rig.source) == (3, 3, 'material')
    assert rig.external_force.direction == pytest.approx([-1, 0, 0])
    # Fingertips press the face centres, normals into the cube.
    for tip in rig.fingertips:
        assert np.abs(tip.frame.position).max() == pytest.approx(rig.edge_length / 2)
        assert tip.frame.rotation[:, 2] @ tip.frame.position < 0


def test_exponents_without_a_sign_are_numbers():
    assert safe_load_yaml('a: 1.0e6\nb: 3e-4\nc: .inf\nd: 1_000\ne: 0.5') == {
        'a': 1.0e6, 'b': 3e-4, 'c': float('inf'), 'd': 1000, 'e': 0.5}


def mutate(raw, path, value):
    data = copy.deepcopy(raw)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize('path, value, message', [
    (('fingertips', 1, 'diameter'), -0.02, r'fingertips\[1\]\.diameter: must be a number > 0'),
    (('fingertips', 0, 'diameter'), 'wide', r'fingertips\[0\]\.diameter: must be a number'),
    (('fingertips', 0, 'poisson_ratio'), 0.7, r'fingertips\[0\]\.poisson_ratio: must be in'),
    (('fingertips', 0, 'youngs_modulus'), float('inf'),
     r'fingertips\[0\]\.youngs_modulus: must be a finite number'),
    (('fingertips', 0, 'normal'), [1, 0], r'fingertips\[0\]\.normal: must be a list of 3'),
    (('fingertips', 0, 'tangent'), [1, 0, 0], r'fingertips\[0\]: .*parallel'),
    (('fingertips', 0, 'diamter'), 0.02, r'fingertips\[0\]\.diamter: unknown key'),
    (('fingertips', 1, 'name'), 'moving', r'fingertips\[1\]\.name: must be a unique'),
    (('contact_model', 'm'), 2, r'contact_model\.m: must be an integer >= 3'),
    (('contact_model', 'n'), 1.5, r'contact_model\.n: must be an integer >= 1'),
    (('contact_model', 'source'), 'magic', r'contact_model\.source: must be one of'),
    (('contact_model', 'contact_area'), 0.0, r'contact_model\.contact_area: must be a number > 0'),
    (('external_force', 'direction'), [0, 0, 0],
     r'external_force\.direction: must not be the zero vector'),
    (('grasp_force',), KeyError, r'grasp_force: missing'),
    (('grasp_force',), float('nan'), r'grasp_force: must be a finite number'),
    (('object', 'edge_length'), True, r'object\.edge_length: must be a number'),
    (('objekt',), {}, r'objekt: unknown key'),
    (('contact_model', 'load_sharing'), 'even', r'contact_model\.load_sharing: must be one of'),
    (('contact_model', 'force_controlled'), 3, r'contact_model\.force_controlled: must be a '),
    (('contact_model', 'force_controlled'), 'left',
     r'contact_model\.force_controlled: names no fingertip'),
])
def test_bad_values_are_named(raw, path, value, message):
    with pytest.raises(ConfigError, match='rig.yaml: ' + message):
        parse_rig(mutate(raw, path, value))


def test_file_level_errors_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match='cannot read rig description'):
        load_rig(tmp_path / 'missing.yaml')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('object: [1, 2\n')
    with pytest.raises(ConfigError, match=r'broken.yaml: .* at line 2') as info:
        load_rig(broken)
    assert '\n' not in str(info.value)
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00')
    with pytest.raises(ConfigError, match='not a UTF-8 text file'):
        load_rig(binary)
    listing = tmp_path / 'list.yaml'
    listing.write_text('- 1\n- 2\n')
    with pytest.raises(ConfigError, match='must be a mapping'):
        load_rig(listing)


def test_the_rig_defines_a_usable_grasp_model():
    rig = load_rig(RIG)
    stiffness = rig.grasp_model().stiffness(rig.grasp_force)
    d = stiffness.displacement(rig.external_wrench(10.0))
    assert np.all(np.isfinite(d)) and d[0] < 0


def test_messages_name_the_key_once_and_handle_odd_files(raw, tmp_path):
    data = mutate(raw, ('fingertips', 0, 'position'), [0.0, float('nan'), 0.0])
    with pytest.raises(ConfigError) as info:
        parse_rig(data)
    assert str(info.value).count('rig.yaml') == 1
    assert 'fingertips[0].position: must be a list of 3 finite numbers' in str(info.value)
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    with pytest.raises(ConfigError, match='empty.yaml: the file is empty'):
        load_rig(empty)
    with pytest.raises(ConfigError, match='not a rig description'):
        parse_rig({'password': 'hunter2'})
    long_value = mutate(raw, ('grasp_force',), 'x' * 500)
    with pytest.raises(ConfigError) as info:
        parse_rig(long_value)
    assert len(str(info.value)) < 120


def _paper(raw):
    return parse_rig(mutate(mutate(raw, ('contact_model', 'force_controlled'), None),
                            ('contact_model', 'load_sharing'), 'equal'))


def test_a_held_fingertip_yields_along_its_normal_and_doubles_the_grasp_axis_compliance(raw):
    """Condensing the held fingertip's normal leaves one contact spring along x, not two."""
    paper = _paper(raw)
    held = parse_rig(mutate(raw, ('contact_model', 'load_sharing'), 'equal'))
    wrench = paper.external_wrench(5.0)
    d_paper = paper.grasp_model().stiffness(30.0).displacement(wrench)
    stiffness = held.grasp_model().stiffness(30.0)
    d_held = stiffness.displacement(wrench)
    assert d_held[0] == pytest.approx(2.0 * d_paper[0], rel=1e-9)
    # The symmetric contacts do not couple x with the turns: those stay the paper's.
    assert d_held[3:] == pytest.approx(d_paper[3:], rel=1e-9, abs=1e-15)
    # The held contact keeps its preload: all of F1 along x is the fixed contact's.
    normals = stiffness.predict_wrench(wrench).contact_wrenches[:, 2]
    assert normals == pytest.approx([30.0, 25.0], rel=1e-9)


def test_load_sharing_needs_a_held_fingertip(raw):
    rig = parse_rig(mutate(raw, ('contact_model', 'force_controlled'), None))
    with pytest.raises(ConfigError, match='load_sharing balance needs two fingertips'):
        rig.grasp_model()


def test_load_sharing_takes_each_contact_at_its_own_normal_force(raw):
    rig = load_rig(RIG)
    model = rig.grasp_model()
    along = model.external_along(10.0 * rig.external_force.direction)
    assert along == pytest.approx(-10.0)
    assert model.contact_loads(30.0, along) == pytest.approx([30.0, 20.0])
    states = model.contact_states(30.0, along)
    equal = _paper(raw).grasp_model()
    assert states[0].area == pytest.approx(equal.contact_states(30.0)[0].area)
    assert states[1].area == pytest.approx(equal.contact_states(20.0)[1].area)
    # The unloaded contact is softer, so the cube turns more than at equal loads.
    turn = model.stiffness(30.0, along).displacement(rig.external_wrench(10.0))[4]
    turn_equal = model.stiffness(30.0).displacement(rig.external_wrench(10.0))[4]
    assert abs(turn) > abs(turn_equal) * 1.03
    with pytest.raises(ConfigError, match='normal force'):
        model.stiffness(30.0, -30.0)  # F1 would unload the fixed contact entirely
