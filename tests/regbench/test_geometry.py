"""SE(3) maps, Kabsch, rotation error and normalisers against closed-form cases."""

from __future__ import annotations

import numpy as np
import pytest

from regbench import geometry as g
from regbench.errors import InvalidInputError


def random_transform(rng: np.random.Generator, angle_deg: float | None = None) -> np.ndarray:
    angle = np.radians(angle_deg if angle_deg is not None else rng.uniform(0, 180))
    return g.make_transform(g.axis_angle_rotation(g.random_unit_vector(rng), angle), rng.normal(size=3))


def test_exp_log_round_trip_including_small_and_near_pi_angles() -> None:
    rng = np.random.default_rng(0)
    for angle in (0.0, 1e-9, 1e-5, 1e-3, 0.5, 2.0, np.pi - 1e-4, np.pi - 1e-7):
        xi = np.concatenate([g.random_unit_vector(rng) * angle, rng.normal(size=3)])
        T = g.se3_exp(xi)
        assert g.rigid_defect(T) is None
        np.testing.assert_allclose(g.se3_log(T), xi, atol=1e-7)


def test_exp_matches_rodrigues_closed_form_about_z() -> None:
    T = g.se3_exp(np.array([0, 0, np.pi / 2, 0, 0, 0]))
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


def test_kabsch_recovers_exact_transform_and_guards_reflections() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(50, 3))
    T = random_transform(rng)
    T_est, ok = g.kabsch(p, g.transform_points(T, p))
    assert ok
    np.testing.assert_allclose(T_est, T, atol=1e-12)
    # A mirrored target has no rotation that fits; the guard still returns det +1.
    T_ref, ok = g.kabsch(p, p * np.array([1, 1, -1]))
    assert ok and np.linalg.det(T_ref[:3, :3]) > 0


def test_kabsch_weights_select_the_weighted_subset() -> None:
    rng = np.random.default_rng(2)
    p = rng.normal(size=(40, 3))
    T = random_transform(rng)
    q = g.transform_points(T, p)
    q[20:] += rng.normal(size=(20, 3))  # corrupt half; zero weight makes them irrelevant
    w = np.r_[np.ones(20), np.zeros(20)]
    np.testing.assert_allclose(g.kabsch(p, q, w)[0], T, atol=1e-12)


def test_kabsch_flags_degenerate_input() -> None:
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    assert g.kabsch(line, line)[1] is False
    assert g.kabsch(np.zeros((2, 3)), np.zeros((2, 3)))[1] is False


@pytest.mark.parametrize("angle", [1e-7, 1e-4, 0.01, 1.0, 45.0, 90.0, 179.0, 179.999])
def test_rotation_error_is_accurate_across_the_range(angle: float) -> None:
    rng = np.random.default_rng(3)
    R0 = g.axis_angle_rotation(g.random_unit_vector(rng), 1.3)
    R1 = g.axis_angle_rotation(g.random_unit_vector(rng), np.radians(angle)) @ R0
    assert g.rotation_error_deg(R1, R0) == pytest.approx(angle, rel=1e-6, abs=1e-12)


def test_rotation_error_stays_accurate_where_arccos_fails() -> None:
    R = g.axis_angle_rotation([0, 0, 1], np.radians(1e-6))
    naive = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert naive == 0.0  # the trace form loses a 1e-6° rotation completely
    assert g.rotation_error_deg(R, np.eye(3)) == pytest.approx(1e-6, rel=1e-6)


def test_invert_and_rigid_checks() -> None:
    rng = np.random.default_rng(4)
    T = random_transform(rng)
    np.testing.assert_allclose(g.invert(T) @ T, np.eye(4), atol=1e-12)
    assert "reflection" in g.rigid_defect(np.diag([1.0, 1.0, -1.0, 1.0]))
    assert "orthonormal" in g.rigid_defect(np.diag([2.0, 1.0, 1.0, 1.0]))
    assert "non-finite" in g.rigid_defect(np.full((4, 4), np.nan))
    with pytest.raises(InvalidInputError, match="pair 7: T_gt"):
        g.as_rigid_transform(np.diag([1.0, 1.0, -1.0, 1.0]), "pair 7: T_gt")
    assert g.as_rigid_transform(np.eye(4).ravel(), "T").shape == (4, 4)


def test_rotation_about_point_keeps_pivot_fixed() -> None:
    pivot = np.array([1.0, -2.0, 3.0])
    T = g.rotation_about_point(g.axis_angle_rotation([1, 1, 0], 0.7), pivot)
    np.testing.assert_allclose(g.transform_points(T, pivot[None]), pivot[None], atol=1e-12)


@pytest.mark.parametrize("make", [g.Normalizer.unit_cube, g.Normalizer.unit_sphere])
def test_normalizer_converts_gt_consistently(make) -> None:
    rng = np.random.default_rng(5)
    src = rng.uniform(-50, 80, size=(200, 3))
    T = random_transform(rng)
    tgt = g.transform_points(T, src)
    norm = make(tgt)
    Tn = norm.transform(T)
    # The normalised GT maps normalised source onto normalised target, with the same rotation.
    np.testing.assert_allclose(g.transform_points(Tn, norm.points(src)), norm.points(tgt), atol=1e-10)
    np.testing.assert_allclose(Tn[:3, :3], T[:3, :3])
    np.testing.assert_allclose(norm.denormalize_transform(Tn), T, atol=1e-10)
    np.testing.assert_allclose(norm.denormalize_points(norm.points(src)), src, atol=1e-10)


def test_unit_cube_has_unit_largest_extent() -> None:
    pts = np.array([[0, 0, 0], [4, 1, 2.0]])
    norm = g.Normalizer.unit_cube(pts)
    n = norm.points(pts)
    assert norm.scale == 4.0
    np.testing.assert_allclose(n.max(0) - n.min(0), [1.0, 0.25, 0.5])
    np.testing.assert_allclose((n.max(0) + n.min(0)) / 2, 0.0)


def test_nearest_rotation_repairs_rounding_only() -> None:
    R = g.axis_angle_rotation([1, 2, 3], 0.7)
    rounded = np.round(R, 3)  # as a GT file with 3 decimals stores it
    fixed = g.nearest_rotation(rounded)
    assert g.rigid_defect(g.make_transform(fixed)) is None
    assert g.rotation_error_deg(fixed, R) < 0.1
    np.testing.assert_allclose(g.nearest_rotation(R), R, atol=1e-12)
