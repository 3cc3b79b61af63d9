"""The stiffness estimator's core against the model library, and its live-stream rules."""

from __future__ import annotations

import math
import re

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from softgrip_ros.errors import ConfigError
from softgrip_ros.model.estimator import (
    EstimatorSettings,
    StiffnessEstimator,
    quaternion_from_rotvec,
    relative_rotvec,
    rig_with_overrides,
)
from softgrip_ros.model.rig import load_rig
from softgrip_ros.resources import config_file
from softgrip_ros.trials.paper import paper_variant

MS = 1_000_000
T0 = 1_000_000_000_000  # ns: any positive clock


@pytest.fixture(scope='module')
def rig():
    return load_rig(config_file('rig.yaml'))


def library(rig, grasp, f1):
    """Return the model library's forward prediction, called as a user of model/ would."""
    model = rig.grasp_model()
    # The default rig shares the load by the force balance: each contact at its own force.
    stiffness = model.stiffness(grasp, model.external_along(f1 * rig.external_force.direction))
    return stiffness, stiffness.predict(f1 * rig.external_force.direction,
                                        rig.external_force.point)


def turned(reference_xyzw, rotvec):
    """Return the orientation a turn ``rotvec`` (reference body frame) reaches."""
    return tuple((Rotation.from_quat(reference_xyzw) * Rotation.from_rotvec(rotvec)).as_quat())


REFERENCE = tuple(Rotation.from_euler('xyz', [3.0, -2.0, 40.0], degrees=True).as_quat())


def grasped(rig, grasp=30.0, **settings):
    """Return an estimator with a grasp, an orientation and a reference captured on request."""
    est = StiffnessEstimator(rig, EstimatorSettings(auto_reference=False, **settings))
    est.on_grasp(T0, grasp, T0)
    est.on_orientation(T0, REFERENCE, T0)
    assert est.capture_reference(T0)[0]
    return est


@pytest.mark.parametrize('grasp, f1', [(30.0, 5.0), (20.0, 1.0), (40.0, 10.0), (30.0, -2.5)])
def test_forward_equals_the_model_library(rig, grasp, f1):
    est = grasped(rig, grasp)
    prediction = est.on_external(T0 + MS, f1, T0 + MS)
    _, expected = library(rig, grasp, f1)
    assert prediction.stamp_ns == T0 + MS
    np.testing.assert_allclose(prediction.displacement, expected.displacement, rtol=1e-12,
                               atol=1e-18)
    np.testing.assert_allclose(prediction.quaternion, expected.pose.quaternion_xyzw,
                               rtol=1e-12, atol=1e-15)
    assert prediction.grasp_force == grasp


@pytest.mark.parametrize('grasp, f1', [(30.0, 5.0), (20.0, 8.0), (40.0, 0.5)])
def test_inverse_recovers_f1_and_the_library_contact_wrenches(rig, grasp, f1):
    # A fine tolerance: the forward rebuilds at every F1 here, so the residual is exact.
    est = grasped(rig, grasp, stiffness_tolerance=0.01)
    stiffness, expected = library(rig, grasp, f1)
    est.on_external(T0 + MS, f1, T0 + MS)
    # With load sharing the inverse takes the contact loads from its own last answer: a fixed
    # point it reaches in a few samples, to a tenth of stiffness_tolerance in the loads.
    for k in range(6):
        inference = est.on_orientation(T0 + (2 + k) * MS,
                                       turned(REFERENCE, expected.displacement[3:]),
                                       T0 + (2 + k) * MS)
    library_estimate = stiffness.infer_force(expected.displacement[3:],
                                             rig.external_force.point,
                                             rig.external_force.direction)
    assert library_estimate.magnitude == pytest.approx(f1, rel=1e-9)
    assert inference.magnitude == pytest.approx(f1, rel=1e-3)
    np.testing.assert_allclose(inference.force, library_estimate.force, rtol=1e-3, atol=1e-12)
    np.testing.assert_allclose(inference.moment,
                               np.cross(rig.external_force.point, inference.force),
                               rtol=1e-9, atol=1e-12)
    at_inferred = stiffness.predict(library_estimate.force, rig.external_force.point)
    np.testing.assert_allclose(inference.contact_wrenches, at_inferred.contact_wrenches_object,
                               rtol=2e-3, atol=2e-3)
    np.testing.assert_allclose(inference.rotation, expected.displacement[3:], rtol=1e-9,
                               atol=1e-15)
    np.testing.assert_allclose(inference.residual, 0.0, atol=1e-12)
    assert inference.condition == pytest.approx(library_estimate.condition, rel=1e-2)


def test_the_paper_model_inverse_is_exact_in_one_sample(rig):
    paper = paper_variant(rig)
    est = grasped(paper, 30.0)
    stiffness, expected = library(paper, 30.0, 5.0)
    inference = est.on_orientation(T0 + 2 * MS, turned(REFERENCE, expected.displacement[3:]),
                                   T0 + 2 * MS)
    assert inference.magnitude == pytest.approx(5.0, rel=1e-9)
    at_inferred = stiffness.predict(inference.force, rig.external_force.point)
    np.testing.assert_allclose(inference.contact_wrenches, at_inferred.contact_wrenches_object,
                               rtol=1e-9, atol=1e-9)


def test_the_residual_is_measured_less_predicted_and_unexplained_turn_is_kept(rig):
    rig = paper_variant(rig)
    est = grasped(rig)
    _, expected = library(rig, 30.0, 4.0)
    est.on_external(T0 + MS, 4.0, T0 + MS)
    twist = np.array([0.002, 0.0, 0.0])  # about the grasp axis: F1 cannot explain it
    inference = est.on_orientation(T0 + 2 * MS,
                                   turned(REFERENCE, expected.displacement[3:] + twist),
                                   T0 + 2 * MS)
    np.testing.assert_allclose(inference.residual, twist, atol=1e-9)
    assert inference.magnitude == pytest.approx(4.0, rel=1e-6)
    assert inference.unexplained == pytest.approx(0.002, rel=1e-6)


@given(st.lists(st.floats(-1.8, 1.8), min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_rotation_helpers_agree_with_scipy(a, b):
    # Turns below pi, where scipy's quaternion has w >= 0 as ours does.
    np.testing.assert_allclose(quaternion_from_rotvec(*a), Rotation.from_rotvec(a).as_quat(),
                               atol=1e-12)
    q_ref = Rotation.from_rotvec(a).as_quat()
    q_now = (Rotation.from_rotvec(a) * Rotation.from_rotvec(b)).as_quat()
    # -q is the same orientation: the turn is taken the short way either way.
    for q in (q_now, -q_now):
        np.testing.assert_allclose(relative_rotvec(tuple(q_ref), tuple(q)), b, atol=1e-9)


def test_k_g_is_rebuilt_only_past_the_tolerance(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(stiffness_tolerance=0.5))
    assert est.on_grasp(T0, 30.0, T0)
    assert not est.on_grasp(T0 + MS, 30.4, T0 + MS)
    assert est.build.grasp_force == 30.0
    assert est.on_grasp(T0 + 2 * MS, 30.6, T0 + 2 * MS)
    assert est.builds == 2
    np.testing.assert_allclose(est.build.matrix, rig.grasp_model().stiffness(30.6).matrix,
                               rtol=1e-12)


@pytest.mark.parametrize('stamp, value, reason', [
    (0, 5.0, 'external force: stamped zero'),
    (T0 - 300 * MS, 5.0, 'external force: stale'),
    (T0 + 300 * MS, 5.0, 'external force: stamped in the future'),
    (T0, math.nan, 'external force: not finite'),
    (T0, math.inf, 'external force: not finite')])
def test_a_bad_sample_gives_no_output_and_a_reason(rig, stamp, value, reason):
    est = grasped(rig)
    assert est.on_external(stamp, value, T0) is None
    assert est.withheld[reason] == 1


def test_stale_or_missing_other_inputs_withhold_outputs(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(auto_reference=False, stale_timeout=0.2))
    assert est.on_external(T0, 1.0, T0) is None
    assert est.withheld['grasp force: none recent'] == 1
    est.on_grasp(T0, 30.0, T0)
    assert est.on_external(T0 + 100 * MS, 1.0, T0 + 100 * MS) is not None
    # The grasp sample is now older than the stale timeout relative to the F1 sample.
    assert est.on_external(T0 + 250 * MS, 1.0, T0 + 250 * MS) is None
    assert est.on_orientation(T0 + 250 * MS, REFERENCE, T0 + 250 * MS) is None
    assert est.withheld['inference: no reference pose'] == 1
    est.on_grasp(T0 + 250 * MS, 1.0, T0 + 250 * MS)  # released
    assert est.on_external(T0 + 251 * MS, 1.0, T0 + 251 * MS) is None
    assert est.withheld['grasp force: below min_grasp'] == 1
    bad_quaternion = (math.nan, 0.0, 0.0, 1.0)
    assert est.on_orientation(T0 + 251 * MS, bad_quaternion, T0 + 251 * MS) is None
    assert est.withheld['orientation: not finite'] == 1


def test_poor_observability_withholds_inference_but_not_prediction(rig):
    est = grasped(rig, max_condition=100.0)  # the default rig's F1 has about 151
    assert est.build.condition == pytest.approx(151.3, rel=1e-3)
    assert est.on_external(T0 + MS, 2.0, T0 + MS) is not None
    assert est.on_orientation(T0 + MS, REFERENCE, T0 + MS) is None
    assert est.withheld['inference: poorly observable'] == 1


def feed_grasp(est, start_ns, seconds, value, rate=80.0, f1=None):
    """Feed grasp samples (and F1 and a still orientation beside them) at ``rate``."""
    stamp = start_ns
    for _ in range(int(seconds * rate)):
        est.offer_orientation(stamp, REFERENCE)
        if f1 is not None:
            est.on_external(stamp, f1, stamp)
        est.on_grasp(stamp, value, stamp)
        stamp += int(1e9 / rate)
    return stamp


def test_the_reference_is_captured_once_per_steady_grasp(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(steady_time=1.0, steady_tolerance=0.3))
    t = feed_grasp(est, T0, 0.5, 10.0)
    t = feed_grasp(est, t, 0.9, 30.0)
    assert est.reference is None  # not yet held for a second
    t = feed_grasp(est, t, 0.3, 30.0)
    assert est.references == 1 and est.reference_grasp == 30.0
    t = feed_grasp(est, t, 3.0, 30.1, f1=5.0)  # F1 steps under a steady grasp: kept
    assert est.references == 1
    t = feed_grasp(est, t, 0.2, 0.5)  # released: no reference, armed again
    assert est.reference is None
    t = feed_grasp(est, t, 2.0, 30.0, f1=1.0)  # pushed: no automatic capture
    assert est.reference is None
    t = feed_grasp(est, t, 1.5, 30.0, f1=0.0)
    assert est.references == 2
    feed_grasp(est, t, 1.5, 33.0)  # moved past reference_rearm: captured again when steady
    assert est.references == 3 and est.reference_grasp == 33.0



def test_an_automatic_capture_waits_for_the_orientation_to_stop_turning(rig):
    # A steady grasp force while the IMU's filter still pulls its tilt back (4 mrad/s for 2 s):
    # the reference waits until the orientation, too, moved at most steady_rotation (1 mrad)
    # over steady_time, i.e. from 0.25 s before the turning stopped on.
    def capture_time(steady_rotation: float) -> float | None:
        est = StiffnessEstimator(rig, EstimatorSettings(
            steady_time=1.0, steady_tolerance=0.3, steady_rotation=steady_rotation))
        base = Rotation.from_quat(REFERENCE)
        stamp, rate = T0, 80.0
        for i in range(int(5.0 * rate)):
            pitch = 0.004 * min(i / rate, 2.0)
            est.offer_orientation(stamp, tuple((base * Rotation.from_euler('y', pitch)).as_quat()))
            est.on_grasp(stamp, 30.0, stamp)
            if est.references:
                return i / rate
            stamp += int(1e9 / rate)
        return None
    assert capture_time(0.1) == pytest.approx(1.0, abs=0.06)    # the force alone: at once
    captured = capture_time(1e-3)
    assert captured is not None and captured >= 1.75 + 0.95

def test_a_noisy_grasp_is_not_steady(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(steady_time=1.0, steady_tolerance=0.3))
    stamp = T0
    for i in range(400):
        est.offer_orientation(stamp, REFERENCE)
        est.on_grasp(stamp, 30.0 + (0.4 if i % 2 else -0.4), stamp)
        stamp += 12_500_000
    assert est.references == 0


def test_capture_by_request_needs_fresh_inputs(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(auto_reference=False))
    assert est.capture_reference(T0) == (False, 'no recent IMU orientation')
    est.offer_orientation(T0, REFERENCE)
    assert est.capture_reference(T0) == (False, 'no recent grasp force')
    est.on_grasp(T0, 1.0, T0)
    ok, message = est.capture_reference(T0)
    assert not ok and 'below min_grasp' in message
    est.on_grasp(T0, 25.0, T0)
    assert est.capture_reference(T0 + 300 * MS) == (False, 'no recent IMU orientation')
    assert est.capture_reference(T0 + MS)[0]


def test_hertz_validity_follows_the_grasp_force(rig):
    est = StiffnessEstimator(rig)
    est.on_grasp(T0, 30.0, T0)
    assert not any(est.build.beyond_hertz)
    est.on_grasp(T0, 40.0, T0)
    assert all(est.build.beyond_hertz)  # 3.7 mm past a third of 10 mm
    assert est.build.indentations[0] == pytest.approx(
        rig.fingertips[0].geometry.at_force(40.0).indentation)


@pytest.mark.parametrize('key, value, message', [
    ('fingertips.moving.diameter', -0.02, 'fingertips[0].diameter: must be a number > 0'),
    ('fingertips.fixed.youngs_modulus', 0.0, 'fingertips[1].youngs_modulus: must be a number'),
    ('fingertips.moving.poisson_ratio', 0.7, 'poisson_ratio: must be in (-1, 0.5]'),
    ('contact_model.m', 2, 'contact_model.m: must be an integer >= 3'),
    ('contact_model.source', 'guess', 'contact_model.source: must be one of'),
    ('fingertips.middle.diameter', 0.02, "no fingertip named 'middle'"),
    ('object.mass', 1.0, 'not a model value that can be changed')])
def test_bad_model_values_are_refused_with_a_reason(rig, key, value, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        rig_with_overrides(rig, {key: value})


def test_a_model_change_rebuilds_with_the_new_values(rig):
    est = grasped(rig)
    before = est.build.matrix.copy()
    softer = rig_with_overrides(rig, {'fingertips.moving.youngs_modulus': 0.3e6,
                                      'fingertips.fixed.youngs_modulus': 0.3e6})
    est.set_rig(softer)
    assert not np.allclose(est.build.matrix, before)
    np.testing.assert_allclose(est.build.matrix, softer.grasp_model().stiffness(30.0).matrix,
                               rtol=1e-12)
    prediction = est.on_external(T0 + MS, 3.0, T0 + MS)
    _, expected = library(softer, 30.0, 3.0)
    np.testing.assert_allclose(prediction.displacement, expected.displacement, rtol=1e-12)


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match='stale_timeout must be a finite number > 0'):
        EstimatorSettings(stale_timeout=math.nan).check()


def test_a_capture_on_request_is_the_grasps_reference_too(rig):
    est = StiffnessEstimator(rig, EstimatorSettings(steady_time=1.0))
    t = feed_grasp(est, T0, 0.5, 30.0)
    assert est.capture_reference(t)[0]
    feed_grasp(est, t, 2.0, 30.0)  # steady for 2 s more: no automatic capture over it
    assert est.references == 1


def test_the_inverse_keeps_its_builds_on_a_grid_of_f1(rig, monkeypatch):
    # The IMU's noise moves the inferred F1 back and forth by a tenth of a newton many times
    # a second: the inverse builds once per grid step (a tenth of stiffness_tolerance) and
    # then reuses it, where it rebuilt K_G at every such move.
    from softgrip_ros.model import estimator as module

    built: list[float] = []
    real = module.build

    def counting(model, rig_, grasp_force, external_force=0.0):
        built.append(external_force)
        return real(model, rig_, grasp_force, external_force)
    monkeypatch.setattr(module, 'build', counting)
    est = grasped(rig, 30.0)
    _, expected = library(rig, 30.0, 5.0)
    turn = np.asarray(expected.displacement[3:])
    inferred = []
    for k in range(200):
        wobble = 1.0 + (0.012 if k % 2 else -0.012)   # +-0.06 N of 5 N, sample to sample
        inference = est.on_orientation(T0 + (1 + k) * MS, turned(REFERENCE, turn * wobble),
                                       T0 + (1 + k) * MS)
        inferred.append(inference.magnitude)
    inverse_builds = [f for f in built if f != 0.0]
    step = module.INVERSE_TOLERANCE * est.settings.stiffness_tolerance
    assert 0 < len(inverse_builds) <= 6, inverse_builds
    assert all(abs(f / step - round(f / step)) < 1e-9 for f in inverse_builds)  # on the grid
    assert np.mean(inferred[-20:]) == pytest.approx(5.0, rel=2e-3)
