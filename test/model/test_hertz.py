"""The material stiffness source: Hertz normal and Mindlin tangential contact."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.hertz import (
    RIGID,
    HemisphereContact,
    Material,
    reduced_modulus,
)

SILICONE = Material(1.0e6, 0.5)


def test_the_rough_sizes_of_model_notes():
    tip = HemisphereContact(0.010, 0.010, SILICONE)
    assert tip.e_star == pytest.approx(1.0e6 / 0.75)
    c = tip.at_force(30.0)
    assert c.contact_radius == pytest.approx(5.5e-3, abs=0.05e-3)
    assert c.indentation == pytest.approx(3.1e-3, abs=0.05e-3)
    assert c.area == pytest.approx(0.96e-4, abs=0.005e-4)
    assert c.normal_stiffness == pytest.approx(14.7e3, abs=0.05e3)
    assert not c.beyond_validity


def test_reduced_modulus_uses_poissons_ratios_of_both_bodies():
    a, b = Material(1.0e6, 0.5), Material(2.0e6, 0.25)
    assert reduced_modulus(a, b) == pytest.approx(1.0 / (0.75 / 1.0e6 + 0.9375 / 2.0e6))
    assert reduced_modulus(a, RIGID) == pytest.approx(1.0e6 / 0.75)


def test_mindlin_tangential_stiffness():
    tip = HemisphereContact(0.010, 0.010, SILICONE)
    c = tip.at_force(30.0)
    g = 1.0e6 / (2 * 1.5)
    assert c.tangential_stiffness == pytest.approx(8 * g / 1.5 * c.contact_radius)
    assert c.patch.kx == c.patch.ky == c.tangential_stiffness
    assert c.patch.kz == c.normal_stiffness


def test_normal_stiffness_is_the_derivative_of_the_hertz_force():
    tip = HemisphereContact(0.015, 0.015, Material(0.3e6, 0.49))
    lo, hi = tip.at_force(19.999), tip.at_force(20.001)
    slope = (hi.normal_force - lo.normal_force) / (hi.indentation - lo.indentation)
    assert tip.at_force(20.0).normal_stiffness == pytest.approx(slope, rel=1e-6)


def test_indentation_past_a_third_of_the_thickness_is_flagged():
    tip = HemisphereContact(0.010, 0.006, SILICONE)
    assert not tip.at_force(2.0).beyond_validity
    deep = tip.at_force(30.0)
    assert deep.indentation > 0.002 and deep.beyond_validity


@given(force=st.floats(0.01, 200.0), factor=st.floats(0.1, 10.0))
def test_scaling_laws(force, factor):
    soft = HemisphereContact(0.010, 0.010, Material(1.0e6, 0.5))
    stiff = HemisphereContact(0.010, 0.010, Material(1.0e6 * factor, 0.5))
    # At a fixed force a ~ E^(-1/3), so k = 2 E* a ~ E^(2/3): linear in E only at fixed area.
    ratio = stiff.at_force(force).normal_stiffness / soft.at_force(force).normal_stiffness
    assert ratio == pytest.approx(factor ** (2.0 / 3.0), rel=1e-9)
    assert soft.at_force(force * 8).contact_radius == pytest.approx(
        2 * soft.at_force(force).contact_radius, rel=1e-9)


@pytest.mark.parametrize('kwargs, message', [
    ({'youngs_modulus': 0.0, 'poisson_ratio': 0.5}, "Young's modulus"),
    ({'youngs_modulus': math.nan, 'poisson_ratio': 0.5}, "Young's modulus"),
    ({'youngs_modulus': 1e6, 'poisson_ratio': 0.6}, "Poisson's ratio"),
])
def test_bad_materials_are_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Material(**kwargs)


def test_bad_forces_and_geometry_are_refused():
    tip = HemisphereContact(0.010, 0.010, SILICONE)
    for force in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match='normal force'):
            tip.at_force(force)
    with pytest.raises(ConfigError, match='fingertip radius'):
        HemisphereContact(-0.01, 0.01, SILICONE)


def test_a_rigid_fingertip_is_refused_and_numpy_numbers_are_accepted():
    with pytest.raises(ConfigError, match='finite Young'):
        HemisphereContact(0.01, 0.01, Material(math.inf, 0.3))
    tip = HemisphereContact(np.float64(0.01), 0.01, Material(np.float32(1e6), np.float64(0.5)))
    assert tip.at_force(np.int64(30)).normal_stiffness == pytest.approx(14.7e3, abs=50)
