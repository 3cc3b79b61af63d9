"""Grasp stiffness: K_G by line-vector transforms, forward prediction and force inversion."""

from __future__ import annotations

import math

from hypothesis import assume, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from softgrip_ros.errors import ConfigError, UnobservableError
from softgrip_ros.model import contact
from softgrip_ros.model.grasp import (
    DEFAULT_MAX_CONDITION,
    ContactFrame,
    GraspStiffness,
    force_wrench,
    grasp_stiffness,
    pose_from_displacement,
    skew,
)
from softgrip_ros.model.hertz import HemisphereContact, Material
from softgrip_ros.model.rig import FingertipSpec, GraspModel


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def springs_in_object_frame(frame: ContactFrame, points, per_point):
    """K of a contact summed spring by spring in the object frame: an independent route."""
    k = np.zeros((6, 6))
    for r, springs in zip(points, per_point):
        where = frame.position + frame.rotation @ r
        for axis in range(3):
            s = frame.rotation[:, axis]
            line = np.concatenate([s, np.cross(where, s)])
            k += springs[axis] * np.outer(line, line)
    return k


vec = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)
position = st.tuples(*[st.floats(-0.06, 0.06)] * 3).map(np.array)


@st.composite
def frames(draw):
    normal = draw(vec)
    tangent = draw(vec)
    assume(np.linalg.norm(normal) > 0.1)
    assume(np.linalg.norm(np.cross(unit(normal), tangent)) > 0.1)
    return ContactFrame.from_normal(draw(position), normal, tangent)


@st.composite
def grasps(draw, min_contacts=2):
    count = draw(st.integers(min_contacts, 4))
    contact_frames = [draw(frames()) for _ in range(count)]
    m, n = draw(st.integers(3, 5)), draw(st.integers(1, 4))
    area = draw(st.floats(1e-5, 3e-4))
    patches = [contact.PatchStiffness(*draw(st.tuples(*[st.floats(1e3, 1e5)] * 3)))
               for _ in range(count)]
    return contact_frames, m, n, area, patches


@settings(max_examples=60, deadline=None)
@given(grasps())
def test_grasp_stiffness_matches_the_spring_by_spring_sum_and_is_spd(grasp):
    contact_frames, m, n, area, patches = grasp
    points = contact.concentric_points(m, n, area)
    k_c = [contact.patch_contact_stiffness(m, n, area, p) for p in patches]
    k_g = grasp_stiffness(contact_frames, k_c)
    direct = sum(springs_in_object_frame(f, points, np.tile([p.kx, p.ky, p.kz], (m * n, 1))
                                         / (m * n)) for f, p in zip(contact_frames, patches))
    assert np.allclose(k_g, direct, rtol=1e-9, atol=1e-9 * np.abs(direct).max())
    assert np.allclose(k_g, k_g.T, rtol=0, atol=1e-9 * np.abs(k_g).max())
    assert np.linalg.eigvalsh(k_g).min() >= -1e-9 * np.abs(k_g).max()


@settings(max_examples=60, deadline=None)
@given(grasps(), vec, position)
def test_forward_then_inverse_recovers_the_force(grasp, force_dir, at):
    contact_frames, m, n, area, patches = grasp
    k_c = [contact.patch_contact_stiffness(m, n, area, p) for p in patches]
    stiffness = GraspStiffness(contact_frames, k_c)
    assume(np.linalg.norm(force_dir) > 0.1)
    force = 5.0 * unit(force_dir)
    rotation = stiffness.displacement(force_wrench(force, at))[3:]
    # With the direction known, the magnitude is recovered wherever the force turns the object.
    try:
        known = stiffness.infer_force(rotation, at, direction=force_dir)
    except UnobservableError as exc:
        # Refused only where the rotation is too weak to carry the force through IMU noise.
        assert 'does not rotate' in str(exc) or 'barely rotates' in str(exc)
        c = stiffness.compliance
        bound = np.linalg.norm(c[3:, :3]) + np.linalg.norm(c[3:, 3:]) * np.linalg.norm(at)
        assert np.linalg.norm(rotation) <= 1.01 * 5.0 * bound / DEFAULT_MAX_CONDITION
    else:
        assert known.force == pytest.approx(force, rel=1e-6, abs=1e-9)
        # The residual is found by Pythagoras: exact to about sqrt(eps) of the rotation.
        assert known.residual <= 1e-7 * np.linalg.norm(rotation)
    # The full vector, wherever this geometry observes it; otherwise a clear refusal.
    try:
        full = stiffness.infer_force(rotation, at, max_condition=1e4)
    except UnobservableError as exc:
        assert 'give its direction' in str(exc) or 'does not rotate' in str(exc)
    else:
        assert full.condition <= 1e4
        assert full.force == pytest.approx(force, rel=1e-6, abs=1e-6)


def rig_model(source='material', diameter=0.020, modulus=1.0e6, contact_area=None):
    tips = []
    for name, x in (('moving', -0.05), ('fixed', 0.05)):
        frame = ContactFrame.from_normal([x, 0, 0], [-np.sign(x), 0, 0], [0, 1, 0])
        tips.append(FingertipSpec(name, frame, HemisphereContact(
            diameter / 2, diameter / 2, Material(modulus, 0.5))))
    return GraspModel(tuple(tips), 3, 3, source, contact_area)


VERTEX = np.array([0.05, 0.05, 0.05])
PUSH = np.array([-1.0, 0.0, 0.0])


def test_a_push_at_the_vertex_moves_the_cube_as_the_paper_reports():
    d = rig_model().stiffness(30.0).displacement(force_wrench(10 * PUSH, VERTEX))
    # x, theta_y and theta_z respond; y, z and theta_x stay zero (section 4.3).
    assert d[0] < 0 and d[4] < 0 and d[5] > 0
    assert d[[1, 2, 3]] == pytest.approx(np.zeros(3), abs=1e-12)


def test_symmetric_grasp_cannot_observe_a_full_force_from_rotation_alone():
    stiffness = rig_model().stiffness(30.0)
    rotation = stiffness.displacement(force_wrench(3 * PUSH, VERTEX))[3:]
    with pytest.raises(UnobservableError, match='give its direction'):
        stiffness.infer_force(rotation, VERTEX)
    estimate = stiffness.infer_force(rotation, VERTEX, direction=PUSH)
    assert estimate.force == pytest.approx(3 * PUSH)
    # A force through the centre turns nothing, so it cannot be inferred from rotation.
    with pytest.raises(UnobservableError, match='does not rotate'):
        stiffness.infer_force(rotation, [0.0, 0.0, 0.0], direction=PUSH)


def test_noise_is_answered_with_its_residual():
    stiffness = rig_model().stiffness(30.0)
    rotation = stiffness.displacement(force_wrench(3 * PUSH, VERTEX))[3:]
    estimate = stiffness.infer_force(rotation + [1e-4, 0, 0], VERTEX, direction=PUSH)
    assert estimate.force == pytest.approx(3 * PUSH, rel=1e-6)
    assert estimate.residual == pytest.approx(1e-4, rel=1e-6)


def test_the_fast_rebuild_equals_the_screw_sum_at_every_grasp_force():
    for source in ('material', 'reference'):
        model = rig_model(source)
        for grasp_force in (5.0, 30.0, 80.0):
            states = model.contact_states(grasp_force)
            k_c = [contact.patch_contact_stiffness(3, 3, s.area, s.patch) for s in states]
            slow = grasp_stiffness(model.frames, k_c)
            fast = model.stiffness(grasp_force).matrix
            assert np.allclose(fast, slow, rtol=1e-9, atol=1e-9 * np.abs(slow).max())


def rotation_per_newton(model, grasp_force=30.0):
    d = model.stiffness(grasp_force).displacement(force_wrench(PUSH, VERTEX))
    return np.linalg.norm(d[3:])


def test_the_trends_of_section_4():
    base = rotation_per_newton(rig_model())
    assert rotation_per_newton(rig_model(), 40.0) < base < rotation_per_newton(rig_model(), 20.0)
    assert rotation_per_newton(rig_model(modulus=0.3e6)) > base
    assert rotation_per_newton(rig_model(diameter=0.030)) < base


@given(factor=st.floats(0.1, 10.0))
def test_grasp_stiffness_is_linear_in_e_at_a_fixed_area(factor):
    soft = rig_model(modulus=1.0e6, contact_area=1e-4).stiffness(30.0).matrix
    stiff = rig_model(modulus=1.0e6 * factor, contact_area=1e-4).stiffness(30.0).matrix
    assert np.allclose(stiff, soft * factor, rtol=1e-9, atol=1e-12 * np.abs(stiff).max())


@settings(deadline=None)
@given(force=st.tuples(*[st.floats(-20.0, 20.0)] * 3), grasp_force=st.floats(5.0, 60.0))
def test_contact_wrenches_balance_the_external_wrench(force, grasp_force):
    stiffness = rig_model().stiffness(grasp_force)
    prediction = stiffness.predict(force, VERTEX)
    total = prediction.contact_wrenches_object.sum(axis=0) + force_wrench(force, VERTEX)
    assert total == pytest.approx(np.zeros(6), abs=1e-9 * (1 + np.abs(force).max()))
    # With no external force only the preloads remain, equal and opposite.
    rest = stiffness.predict([0, 0, 0], VERTEX).contact_wrenches
    assert rest[:, 2] == pytest.approx([grasp_force, grasp_force])


def test_pose_reads_the_rotation_vector():
    pose = pose_from_displacement([1e-3, 0, 0, 0, 0, 0.02])
    assert pose.position == pytest.approx([1e-3, 0, 0])
    assert pose.quaternion_xyzw == pytest.approx(Rotation.from_rotvec([0, 0, 0.02]).as_quat())


def test_a_grasp_that_restrains_nothing_is_refused():
    frame = ContactFrame.from_normal([0, 0, 0], [0, 0, 1], [1, 0, 0])
    with pytest.raises(UnobservableError, match='singular'):
        GraspStiffness([frame], [np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])])


def test_contact_frames_are_right_handed_and_refuse_bad_axes():
    frame = ContactFrame.from_normal([0, 0, 0], [0, 0, 2], [1, 0.1, 0.3])
    assert frame.rotation.T @ frame.rotation == pytest.approx(np.eye(3))
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)
    assert frame.rotation[:, 2] == pytest.approx([0, 0, 1])
    with pytest.raises(ConfigError, match='parallel'):
        ContactFrame.from_normal([0, 0, 0], [0, 0, 1], [0, 0, 3])
    with pytest.raises(ConfigError, match='finite'):
        ContactFrame.from_normal([0, math.nan, 0], [0, 0, 1], [1, 0, 0])
    assert skew([1, 2, 3]) @ np.array([4, 5, 6]) == pytest.approx(np.cross([1, 2, 3], [4, 5, 6]))


@settings(max_examples=40)
@given(grasps())
def test_si_in_si_out_a_change_of_length_unit_scales_each_block_by_its_dimension(grasp):
    contact_frames, m, n, area, patches = grasp
    cm = 100.0  # the same grasp, lengths in centimetres
    k_si = grasp_stiffness(contact_frames,
                           [contact.patch_contact_stiffness(m, n, area, p) for p in patches])
    frames_cm = [ContactFrame(f.position * cm, f.rotation) for f in contact_frames]
    patches_cm = [contact.PatchStiffness(p.kx / cm, p.ky / cm, p.kz / cm) for p in patches]
    k_cm = grasp_stiffness(frames_cm, [contact.patch_contact_stiffness(m, n, area * cm ** 2, p)
                                       for p in patches_cm])
    # N/m -> N/cm is 1/100, N stays, N*m/rad -> N*cm/rad is 100.
    scale = np.diag([cm ** -0.5] * 3 + [cm ** 0.5] * 3)
    expected = scale @ k_si @ scale
    assert np.allclose(k_cm, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_a_direction_that_barely_rotates_the_object_is_refused_not_answered():
    stiffness = rig_model().stiffness(30.0)
    # Almost along the line through the centre: the rotation is all but blind to it.
    towards_centre = -unit(VERTEX)
    skewed = unit(towards_centre + 1e-6 * np.array([0.0, 1.0, -1.0]))
    with pytest.raises(UnobservableError, match='barely rotates'):
        stiffness.inverter(VERTEX, skewed)
    # The rig's own F1 is well observed, and the condition says how well.
    inverter = stiffness.inverter(VERTEX, PUSH)
    assert 1.0 <= inverter.condition < 1e3


def test_predictions_outside_the_small_displacement_range_are_flagged():
    stiffness = rig_model().stiffness(30.0)
    assert stiffness.predict(PUSH, VERTEX).small_displacement
    assert not stiffness.predict([0.0, 0.0, -100.0], VERTEX).small_displacement


def test_a_nearly_dependent_stiffness_is_refused():
    rng = np.random.default_rng(3)
    basis = rng.normal(size=(6, 5))
    nearly = basis @ basis.T + 1e-14 * np.eye(6)
    frame = ContactFrame.from_normal([0, 0, 0], [0, 0, 1], [1, 0, 0])
    with pytest.raises(UnobservableError, match='scaled condition'):
        GraspStiffness([frame], [nearly])


def test_contact_stiffnesses_must_be_symmetric_6x6():
    frame = ContactFrame.from_normal([0, 0, 0], [0, 0, 1], [1, 0, 0])
    with pytest.raises(ConfigError, match='6x6'):
        grasp_stiffness([frame], [np.ones(6)])
    lopsided = np.eye(6)
    lopsided[0, 1] = 1.0
    with pytest.raises(ConfigError, match='symmetric'):
        grasp_stiffness([frame], [lopsided])


def test_unbalanced_preloads_are_refused():
    model = rig_model()
    frames = model.frames
    k_c = [np.eye(6)] * 2
    GraspStiffness(frames, k_c, [30.0, 30.0])  # opposing fingertips balance
    with pytest.raises(ConfigError, match='do not balance'):
        GraspStiffness(frames, k_c, [30.0, 20.0])


def test_the_fast_rebuild_equals_the_screw_sum_with_a_fixed_area_too():
    for source in ('material', 'reference'):
        model = rig_model(source, contact_area=0.5e-4)
        states = model.contact_states(30.0)
        k_c = [contact.patch_contact_stiffness(3, 3, s.area, s.patch) for s in states]
        slow = grasp_stiffness(model.frames, k_c)
        assert np.allclose(model.stiffness(np.float64(30.0)).matrix, slow, rtol=1e-9,
                           atol=1e-9 * np.abs(slow).max())
