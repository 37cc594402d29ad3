"""Every metric against closed-form cases."""

from __future__ import annotations

import numpy as np
import pytest

from regbench import metrics as m
from regbench.geometry import axis_angle_rotation, make_transform
from regbench.rgbd import RGBDFrame
from regbench.types import Pair, PointCloud


def grid(n: int = 5, spacing: float = 1.0) -> np.ndarray:
    ax = np.arange(n) * spacing
    return np.stack(np.meshgrid(ax, ax, [0.0]), -1).reshape(-1, 3)


def test_rre_and_rte_closed_form() -> None:
    T_gt = make_transform(np.eye(3), [1.0, 2.0, 3.0])
    T_est = make_transform(axis_angle_rotation([0, 1, 0], np.radians(30)), [1.0, 2.0, 3.5])
    assert m.rre_deg(T_est, T_gt) == pytest.approx(30.0)
    assert m.rte_m(T_est, T_gt) == pytest.approx(0.5)


def test_rmse_gt_of_pure_translation_is_its_length() -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3))
    assert m.rmse_gt(pts, make_transform(t=[0.3, 0.4, 0]), np.eye(4)) == pytest.approx(0.5)


def test_rmse_gt_of_rotation_about_z_on_unit_circle() -> None:
    # Points on the unit circle rotated by θ move by the chord 2 sin(θ/2).
    phi = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    pts = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    theta = np.radians(60)
    T = make_transform(axis_angle_rotation([0, 0, 1], theta))
    assert m.rmse_gt(pts, T, np.eye(4)) == pytest.approx(2 * np.sin(theta / 2))


def test_chamfer_of_shifted_grid_is_unsquared_mean() -> None:
    src = grid(5, 1.0)
    # Shifting by 0.25 along z: every point's nearest neighbour is its own copy at 0.25.
    assert m.chamfer(src, src + [0, 0, 0.25], np.eye(4)) == pytest.approx(0.25)
    # And the transform is applied to the source first.
    assert m.chamfer(src, src + [0, 0, 0.25], make_transform(t=[0, 0, 0.25])) == pytest.approx(0.0)


def test_chamfer_is_asymmetric_average() -> None:
    # Target has one extra far point: source→target mean 0, target→source mean = 10 / (n + 1).
    src = grid(3)
    tgt = np.vstack([src, [[1.0, 1.0, 10.0]]])
    expected = 0.5 * (0.0 + 10.0 / len(tgt))
    assert m.chamfer(src, tgt, np.eye(4)) == pytest.approx(expected)


def test_hit_rate_and_inlier_rmse_closed_form() -> None:
    tgt = grid(4)
    src = tgt.copy()
    src[:8, 2] += 0.1  # 8 of 16 points 0.1 away, the rest exact
    src[8:12, 2] += 0.3  # 4 points 0.3 away (outside τ = 0.2)
    src[12:, 2] += 5.0  # far
    fitness, rmse = m.hit_rate_and_inlier_rmse(src, tgt, np.eye(4), 0.2)
    assert fitness == pytest.approx(8 / 16)
    assert rmse == pytest.approx(0.1)
    assert m.hit_rate_and_inlier_rmse(src, tgt, np.eye(4), 0.01) == (0.0, 0.0)


def test_hit_rate_matches_open3d_evaluate_registration() -> None:
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(1)
    tgt = rng.uniform(0, 1, size=(2000, 3))
    src = tgt[:1500] + rng.normal(scale=0.01, size=(1500, 3))
    T = make_transform(axis_angle_rotation([1, 0, 0], 0.02), [0.01, 0, 0])
    a, b = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
    a.points, b.points = o3d.utility.Vector3dVector(src), o3d.utility.Vector3dVector(tgt)
    ref = o3d.pipelines.registration.evaluate_registration(a, b, 0.02, T)
    fitness, rmse = m.hit_rate_and_inlier_rmse(src, tgt, T, 0.02)
    assert fitness == pytest.approx(ref.fitness, abs=1e-12)
    assert rmse == pytest.approx(ref.inlier_rmse, rel=1e-9)


def test_rmse_3dmatch_zero_at_gt_and_translation_closed_form() -> None:
    info = np.diag([4.0, 4.0, 4.0, 1.0, 1.0, 1.0])
    T_gt = make_transform(axis_angle_rotation([0, 0, 1], 0.3), [1, 2, 3])
    assert m.rmse_3dmatch(T_gt, T_gt, info) == pytest.approx(0.0, abs=1e-12)
    # A translation error δ along x (in the GT frame) gives sqrt(4 δ² / 4) = δ.
    T_est = T_gt @ make_transform(t=[0.1, 0, 0])
    assert m.rmse_3dmatch(T_est, T_gt, info) == pytest.approx(0.1)


def test_quaternion_of_known_rotations() -> None:
    q = m._quaternion_wxyz(axis_angle_rotation([0, 0, 1], np.pi / 2))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    q = m._quaternion_wxyz(axis_angle_rotation([1, 0, 0], np.pi))  # trace −1 branch
    np.testing.assert_allclose(np.abs(q), [0, 1, 0, 0], atol=1e-12)


def test_compute_metrics_rows_and_units() -> None:
    pts = grid(6, 0.1)
    pair = Pair("p", PointCloud(pts), PointCloud(pts + [0.05, 0, 0]), T_gt=make_transform(t=[0.05, 0, 0]))
    rows = m.compute_metrics(pair, np.eye(4), taus=[0.02, 0.1])
    by = {(r.metric, r.param): r for r in rows}
    assert by[("rte_m", None)].value == pytest.approx(0.05)
    assert by[("rte_norm", None)].value == pytest.approx(0.05 / pair.scale)
    assert by[("rre_deg", None)].value == pytest.approx(0.0)
    assert by[("hit_rate", 0.02)].value == 0.0
    assert by[("hit_rate", 0.1)].value == 1.0
    assert by[("inlier_rmse_m", 0.1)].unit == "m"
    assert ("rmse_3dmatch_m", None) not in by  # needs gt_info
    no_gt = Pair("q", PointCloud(pts), PointCloud(pts))
    names = {r.metric for r in m.compute_metrics(no_gt, np.eye(4), taus=[0.02])}
    assert names == {"chamfer_m", "hit_rate", "inlier_rmse_m"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compute_metrics_equals_the_single_metric_functions(seed: int) -> None:
    """compute_metrics shares one exact source → target query between the chamfer and every τ; each
    value equals the stand-alone function's (its own bounded query per τ) exactly."""
    rng = np.random.default_rng(seed)
    src, tgt = rng.normal(size=(700, 3)), rng.normal(size=(650, 3))
    T = make_transform(axis_angle_rotation(rng.normal(size=3), 0.3), 0.2 * rng.normal(size=3))
    taus = [0.01, 0.05, 0.2, 5.0]
    by = {
        (r.metric, r.param): r.value
        for r in m.compute_metrics(Pair("p", PointCloud(src), PointCloud(tgt)), T, taus=taus)
    }
    assert by[("chamfer_m", None)] == m.chamfer(src, tgt, T)
    for tau in taus:
        assert (by[("hit_rate", tau)], by[("inlier_rmse_m", tau)]) == m.hit_rate_and_inlier_rmse(
            src, tgt, T, tau
        )
    assert 0 < by[("hit_rate", 0.2)] < 1  # the τ's cut inside the distances: the test can tell them apart


def test_every_metric_declares_unit_and_direction() -> None:
    for spec in m.METRICS.values():
        assert spec.unit and spec.direction in ("lower", "higher")
    assert m.metric_key("hit_rate", 0.05) == "hit_rate@0.05"
    assert m.metric_key("rre_deg", None) == "rre_deg"


# --- chamfer_urr (UR&R / PointMBF / OG-UPCR) --------------------------------------------------------


def _frame(depth: np.ndarray, K: np.ndarray, T_cloud_cam: np.ndarray | None = None) -> RGBDFrame:
    return RGBDFrame(np.zeros((*depth.shape, 3)), depth, K, T_cloud_cam=T_cloud_cam)


def _brute_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return float(d2.min(axis=1).mean() + d2.min(axis=0).mean())


def _random_motion(rng: np.random.Generator, deg: float, shift: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return make_transform(axis_angle_rotation(axis, np.radians(deg)), shift * rng.normal(size=3))


@pytest.mark.parametrize("seed", range(3))
def test_chamfer_urr_matches_brute_force(seed: int) -> None:
    """Every pixel (a quarter of them invalid, at the camera centre) of both frames in source coordinates:
    view 1 (the target) is mapped by inv(T_est) vs inv(T_gt); squared NN distances, mean per direction."""
    rng = np.random.default_rng(seed)
    K = np.array([[40.0, 0.0, 3.5], [0.0, 42.0, 2.5], [0.0, 0.0, 1.0]])
    depths = [rng.uniform(0.5, 3.0, shape) * (rng.random(shape) > 0.25) for shape in ((6, 8), (5, 7))]
    T_cc = _random_motion(rng, 20.0, 0.3)  # the source cloud was moved (a perturbation)
    source, target = _frame(depths[0], K, T_cc), _frame(depths[1], K)
    T_gt, T_est = _random_motion(rng, 30.0, 0.5), _random_motion(rng, 30.0, 0.5)
    view0 = source.camera_points() @ T_cc[:3, :3].T + T_cc[:3, 3]
    view1 = target.camera_points()
    pred = np.vstack([view0, m.transform_points(np.linalg.inv(T_est), view1)])
    gt = np.vstack([view0, m.transform_points(np.linalg.inv(T_gt), view1)])
    assert m.chamfer_urr(source, target, T_est, T_gt) == pytest.approx(_brute_chamfer(pred, gt), rel=1e-10)
    assert m.chamfer_urr(source, target, T_gt, T_gt) == 0.0


def test_chamfer_urr_hand_case() -> None:
    """Source: one invalid pixel (at the origin). Target: one pixel at depth 1 on the axis, (0, 0, 1).

    T_gt = I and T_est shifts x by 0.1 m, so the predicted target point is (−0.1, 0, 1):
    P = {0, (−0.1, 0, 1)}, G = {0, (0, 0, 1)}; each direction averages 0.01 m² over 2 points, so
    0.005 + 0.005 = 0.01 m² (= 10 on the ×10³ scale the tables print)."""
    K = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    source, target = _frame(np.zeros((1, 1)), K), _frame(np.ones((1, 1)), K)
    T_est = make_transform(t=[0.1, 0.0, 0.0])
    assert m.chamfer_urr(source, target, T_est, np.eye(4)) == pytest.approx(0.01)
    pair = Pair(
        "p",
        PointCloud(np.eye(3)),
        PointCloud(np.eye(3)),
        T_gt=np.eye(4),
        source_rgbd=source,
        target_rgbd=target,
    )
    by = {r.metric: r for r in m.compute_metrics(pair, T_est, taus=[0.1])}
    assert by["chamfer_urr"].value == pytest.approx(0.01) and by["chamfer_urr"].unit == "m2"
    assert by["chamfer_urr_x1e3"].value == pytest.approx(10.0) and by["chamfer_urr_x1e3"].unit == "1e-3 m2"
    no_gt = {r.metric for r in m.compute_metrics(pair.replace(T_gt=None), T_est, taus=[0.1])}
    assert "chamfer_urr" not in no_gt  # a GT metric
