"""The stiffness estimator's parameters, without ROS: one spec for the node and the core."""

from __future__ import annotations

import math

import pytest
import yaml

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.estimator import (
    MODEL_PARAMETERS,
    SETTINGS_PARAMETERS,
    EstimatorParameters,
    EstimatorSettings,
    model_values,
)
from softgrip_ros.model.rig import load_rig
from softgrip_ros.parameters import defaults
from softgrip_ros.resources import config_file


@pytest.fixture(scope='module')
def rig():
    return load_rig(config_file('rig.yaml'))


def test_the_settings_defaults_are_the_specs_and_what_the_node_ships():
    shipped = yaml.safe_load(config_file('stiffness_estimator.yaml').read_text())
    shipped = shipped['/**/stiffness_estimator']['ros__parameters']
    settings = EstimatorSettings()
    for param in SETTINGS_PARAMETERS:
        assert getattr(settings, param.name) == param.default == shipped[param.name]


def test_the_settings_accept_exactly_the_specs_ranges():
    for param in SETTINGS_PARAMETERS:
        if param.kind == 'boolean':
            continue
        EstimatorSettings(**{param.name: param.low}).check()
        EstimatorSettings(**{param.name: param.high}).check()
        with pytest.raises(ConfigError, match=f'estimator setting {param.name} must be'):
            EstimatorSettings(**{param.name: param.high * 2.0}).check()
        with pytest.raises(ConfigError, match='must be a finite number > 0'):
            EstimatorSettings(**{param.name: math.nan}).check()


def test_the_model_values_are_the_rig_files_by_parameter_name(rig):
    values = model_values(rig)
    assert list(values) == [f'fingertips.{tip}.{key}' for tip in ('moving', 'fixed')
                            for key in ('diameter', 'thickness', 'youngs_modulus',
                                        'poisson_ratio')] + [
        'contact_model.m', 'contact_model.n', 'contact_model.source']
    assert values['fingertips.moving.diameter'] == 0.02 and values['contact_model.m'] == 3
    for name, value in values.items():
        spec = [p for p in MODEL_PARAMETERS if p.matches(name)]
        assert len(spec) == 1, name
        assert type(value) is type(spec[0].default)
    # The spec's defaults, shown in docs/ESTIMATOR.md, are the installed rig's.
    assert {p.name.split('.')[-1]: p.default for p in MODEL_PARAMETERS} == {
        name.split('.')[-1]: value for name, value in values.items()}


def parameters(rig):
    return EstimatorParameters(rig, 'test', defaults(SETTINGS_PARAMETERS), model_values(rig))


def test_a_change_is_refused_with_its_reason_and_leaves_the_values(rig):
    p = parameters(rig)
    assert p.refusal({'fingertips.moving.diameter': -0.02}, 30.0) == (
        'test: fingertips[0].diameter: must be a number > 0, got -0.02')
    assert 'contact_model.n' in p.refusal({'contact_model.n': 0}, None)
    assert 'min_grasp' in p.refusal({'min_grasp': -1.0}, None)
    assert p.refusal({'frame_id': 'elsewhere', 'min_grasp': 3.0}, 30.0) == ''  # not judged here
    assert p.model_values == model_values(rig) and p.settings() == EstimatorSettings()


def test_an_accepted_change_is_taken_and_says_what_it_changed(rig):
    p = parameters(rig)
    assert p.update({'min_grasp': 3.0}) == (True, False)
    assert p.settings().min_grasp == 3.0
    assert p.update({'fingertips.moving.youngs_modulus': 0.3e6, 'rig_file': ''}) == (
        False, True)
    softer = p.rig(30.0)
    assert softer.fingertips[0].geometry.fingertip.youngs_modulus == 0.3e6
    assert p.rig().fingertips[1].geometry.fingertip.youngs_modulus == 1.0e6
