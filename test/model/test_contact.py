"""Contact stiffness of one fingertip: the paper's tables, its closed form and the screw sum."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from softgrip_ros.errors import ConfigError
from softgrip_ros.model import contact

CM2 = 1.0e-4  # m^2

# The paper's Table 1 (psi_rx = psi_ry) and Table 2 (psi_rz), cm^2, for n = 1..8, any m >= 3.
TABLE1 = [0.159, 0.119, 0.106, 0.099, 0.095, 0.092, 0.090, 0.089]
TABLE2 = [0.318, 0.238, 0.212, 0.199, 0.191, 0.185, 0.181, 0.179]


def printed(exact: float, cell: float) -> bool:
    """Whether a three-decimal cell is the exact value, rounded or truncated (docs/MODEL.md)."""
    return math.floor(1000 * exact + 1e-9) / 1000 == cell or round(exact, 3) == cell


@pytest.mark.parametrize('m', [3, 4, 5, 6])
@pytest.mark.parametrize('n', range(1, 9))
def test_tables_1_and_2_are_reproduced_for_every_m_and_n(m, n):
    psi = contact.stiffness_coefficients(m, n, CM2)
    psi_rx, psi_ry, psi_rz = (v / CM2 for v in (psi.psi_rx, psi.psi_ry, psi.psi_rz))
    assert printed(psi_rx, TABLE1[n - 1]), (psi_rx, TABLE1[n - 1])
    assert printed(psi_ry, TABLE1[n - 1]), (psi_ry, TABLE1[n - 1])
    assert printed(psi_rz, TABLE2[n - 1]), (psi_rz, TABLE2[n - 1])


def test_the_table_check_can_fail():
    # A value a whole digit off is neither the rounded nor the truncated cell.
    assert not printed(0.1601, 0.159)
    assert printed(0.09284, 0.092) and printed(0.19894, 0.199)


def three_decimals(exact: float) -> float:
    """Return the three-decimal cell the paper would print for an exact value (truncated)."""
    return math.floor(1000 * exact + 1e-9) / 1000


def test_the_papers_rotational_stiffness_comes_from_n_8_and_its_differences():
    patch = contact.reference_patch(CM2)
    assert (patch.kx, patch.ky, patch.kz) == pytest.approx((16700.0, 16700.0, 50000.0))
    psi = contact.stiffness_coefficients(3, 8, CM2)
    k = contact.closed_form_diagonal(psi, patch)
    # Exact model values in N*cm/rad (SI N*m/rad times 100).
    k_rx, k_ry, k_rz = k[3] * 100, k[4] * 100, k[5] * 100
    assert k_rx == pytest.approx(44.762, abs=5e-4) and k_ry == pytest.approx(k_rx)
    assert k_rz == pytest.approx(29.901, abs=5e-4)
    # The printed numbers follow from the model's own Table 2 cell for n = 8, in N/cm.
    cell = three_decimals(psi.psi_rz / CM2)
    kz_n_per_cm, kx_n_per_cm = patch.kz / 100, patch.kx / 100
    printed_rx = round(cell / 2 * kz_n_per_cm, 2)
    printed_rz = math.floor(cell * kx_n_per_cm * 100) / 100
    assert (printed_rx, printed_rz) == (44.75, 29.89)
    # Reference 35: k_rx = k_ry = 42, k_rz = 27; the paper's differences 6.5 % and 10.7 %.
    assert math.floor(1000 * (printed_rx - 42) / 42) / 10 == 6.5
    assert round(100 * (printed_rz - 27) / 27, 1) == 10.7
    # Any other n gives other numbers: the check can fail.
    other = three_decimals(contact.stiffness_coefficients(3, 7, CM2).psi_rz / CM2)
    assert round(other / 2 * kz_n_per_cm, 2) != 44.75


def test_the_twist_term_pairs_each_spring_with_the_offset_across_it():
    # An elliptic point set: psi_rx != psi_ry, so the pairing of Kx and Ky shows.
    angles = np.arange(8) * math.pi / 4
    points = np.column_stack([0.006 * np.cos(angles), 0.002 * np.sin(angles), np.zeros(8)])
    patch = contact.PatchStiffness(1000.0, 5000.0, 20000.0)
    screw = contact.contact_stiffness(points, np.array([patch.kx, patch.ky, patch.kz]) / 8)
    psi = contact.StiffnessCoefficients(float(np.mean(points[:, 1] ** 2)),
                                        float(np.mean(points[:, 0] ** 2)), 0.0)
    closed = contact.closed_form_contact_stiffness(psi, patch)
    assert np.allclose(screw, closed, rtol=1e-12, atol=1e-9)
    swapped = psi.psi_rx * patch.ky + psi.psi_ry * patch.kx
    assert not math.isclose(screw[5, 5], swapped, rel_tol=0.1)


def test_the_text_choice_m3_n3_would_give_other_numbers():
    k = contact.closed_form_diagonal(contact.stiffness_coefficients(3, 3, CM2),
                                     contact.reference_patch(CM2))
    assert round(k[3] * 100, 2) == 53.05
    assert round(k[5] * 100, 2) == 35.44


@given(m=st.integers(3, 12), n=st.integers(1, 12),
       area=st.floats(1e-8, 1e-2, allow_nan=False))
def test_psi_closed_form_matches_the_sum_over_points(m, n, area):
    summed = contact.stiffness_coefficients(m, n, area)
    closed = contact.stiffness_coefficients_closed_form(n, area)
    assert summed.psi_rx == pytest.approx(closed.psi_rx, rel=1e-12)
    assert summed.psi_ry == pytest.approx(closed.psi_ry, rel=1e-12)
    assert summed.psi_rz == pytest.approx(closed.psi_rz, rel=1e-12)


def test_the_layout_is_equal_area_rings_at_the_papers_angles():
    points = contact.concentric_points(4, 2, CM2)
    radii = np.hypot(points[:, 0], points[:, 1]).reshape(2, 4)
    assert radii[0] == pytest.approx(np.full(4, math.sqrt(CM2 / (2 * math.pi))))
    assert radii[1] == pytest.approx(np.full(4, math.sqrt(CM2 / math.pi)))
    expected = np.array([1, 2, 3, 4]) * math.pi / 2
    unit = points[:4, :2] / radii[0][:, None]
    assert unit == pytest.approx(np.column_stack([np.cos(expected), np.sin(expected)]))
    assert np.all(points[:, 2] == 0.0)


stiffness = st.floats(0.0, 1e6, allow_nan=False)


@settings(max_examples=60)
@given(m=st.integers(3, 10), n=st.integers(1, 10), area=st.floats(1e-7, 1e-3),
       kx=stiffness, ky=stiffness, kz=stiffness)
def test_closed_form_equals_the_screw_sum_for_the_concentric_layout(m, n, area, kx, ky, kz):
    patch = contact.PatchStiffness(kx, ky, kz)
    screw = contact.patch_contact_stiffness(m, n, area, patch)
    closed = contact.closed_form_contact_stiffness(
        contact.stiffness_coefficients_closed_form(n, area), patch)
    scale = max(kx, ky, kz, 1.0)
    assert np.allclose(screw, closed, rtol=1e-9, atol=1e-12 * scale)



@settings(max_examples=60)
@given(m=st.integers(3, 10), n=st.integers(1, 10), area=st.floats(1e-7, 1e-3),
       kx=stiffness, ky=stiffness, kz=stiffness)
def test_the_live_diagonal_is_the_screw_sum_of_the_concentric_layout(m, n, area, kx, ky, kz):
    # concentric_diagonal is what model/rig.py builds the live grasp stiffness from.
    psi = contact.stiffness_coefficients_closed_form(n, area).psi_rx
    live = np.diag(contact.concentric_diagonal(kx, ky, kz, psi))
    screw = contact.patch_contact_stiffness(m, n, area, contact.PatchStiffness(kx, ky, kz))
    assert np.allclose(live, screw, rtol=1e-9, atol=1e-12 * max(kx, ky, kz, 1.0))

points_strategy = st.integers(1, 30).flatmap(lambda count: st.tuples(
    st.lists(st.tuples(*[st.floats(-0.02, 0.02)] * 3), min_size=count, max_size=count),
    st.lists(st.tuples(*[stiffness] * 3), min_size=count, max_size=count)))


@settings(max_examples=80)
@given(points_strategy)
def test_contact_stiffness_is_symmetric_positive_semidefinite(data):
    points, springs = data
    k = contact.contact_stiffness(points, springs)
    assert np.allclose(k, k.T, rtol=0, atol=1e-9 * max(1.0, np.abs(k).max()))
    eigenvalues = np.linalg.eigvalsh(k)
    assert eigenvalues.min() >= -1e-9 * max(1.0, eigenvalues.max())


@settings(max_examples=60)
@given(m=st.integers(3, 9), n=st.integers(1, 6), area=st.floats(1e-6, 1e-3),
       angle=st.floats(0.0, 2 * math.pi), kx=stiffness, ky=stiffness, kz=stiffness)
def test_rotating_the_points_about_the_normal_changes_nothing(m, n, area, angle, kx, ky, kz):
    points = contact.concentric_points(m, n, area)
    c, s = math.cos(angle), math.sin(angle)
    rotated = points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    per_point = np.array([kx, ky, kz]) / (m * n)
    original = contact.contact_stiffness(points, per_point)
    turned = contact.contact_stiffness(rotated, per_point)
    assert np.allclose(original, turned, rtol=1e-9, atol=1e-12 * max(kx, ky, kz, 1.0))


def test_two_points_are_not_rotation_invariant():
    # The invariance needs m >= 3: a pair of points has a preferred axis, and the test sees it.
    points = np.array([[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    c, s = math.cos(0.5), math.sin(0.5)
    rotated = points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    assert not np.allclose(contact.contact_stiffness(points, (1.0, 1.0, 1.0)),
                           contact.contact_stiffness(rotated, (1.0, 1.0, 1.0)))


@given(area=st.floats(1e-7, 1e-2), factor=st.floats(0.01, 100.0))
def test_reference_stiffness_is_linear_in_area_and_the_screw_sum_in_k(area, factor):
    base = contact.reference_patch(area)
    scaled = contact.reference_patch(area * factor)
    assert scaled.kz == pytest.approx(base.kz * factor, rel=1e-12)
    per_area = tuple(v * factor for v in contact.REFERENCE_PER_AREA)
    stiffer = contact.reference_patch(area, per_area)
    assert (stiffer.kx, stiffer.ky, stiffer.kz) == pytest.approx(
        (base.kx * factor, base.ky * factor, base.kz * factor), rel=1e-12)
    k1 = contact.patch_contact_stiffness(3, 3, area, base)
    k2 = contact.patch_contact_stiffness(
        3, 3, area, contact.PatchStiffness(base.kx * factor, base.ky * factor, base.kz * factor))
    assert np.allclose(k2, k1 * factor, rtol=1e-12, atol=1e-12 * np.abs(k2).max())


def test_si_in_si_out_for_one_square_centimetre():
    k = contact.patch_contact_stiffness(3, 8, CM2, contact.reference_patch(CM2))
    assert k[2, 2] == pytest.approx(50000.0)  # N/m
    assert k[3, 3] == pytest.approx(9 / (32 * math.pi) * CM2 * 50000.0)  # N*m/rad


@pytest.mark.parametrize('m, n, area, message', [
    (2, 1, CM2, 'm must be an integer >= 3'),
    (3, 0, CM2, 'n must be an integer >= 1'),
    (3, 1, 0.0, 'area must be a finite number > 0'),
    (3, 1, -1.0, 'area must be a finite number > 0'),
    (3, 1, math.nan, 'area must be a finite number > 0'),
    (3, 1, math.inf, 'area must be a finite number > 0'),
    (3.5, 1, CM2, 'm must be an integer >= 3'),
    (1000, 1000, CM2, 'at most 100000 points'),
])
def test_bad_layouts_are_refused_by_name(m, n, area, message):
    with pytest.raises(ConfigError, match=message):
        contact.concentric_points(m, n, area)


def test_numpy_numbers_are_numbers():
    points = contact.concentric_points(np.int64(3), np.int64(2), np.float32(1e-4))
    assert points.shape == (6, 3)


def test_bad_springs_are_refused():
    with pytest.raises(ConfigError, match='finite and >= 0'):
        contact.contact_stiffness([[0.0, 0.0, 0.0]], [1.0, math.nan, 1.0])
    with pytest.raises(ConfigError, match='shape'):
        contact.contact_stiffness([[0.0, 0.0]], [1.0, 1.0, 1.0])
