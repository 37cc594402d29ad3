"""Open3D point-to-point and point-to-plane ICP: conformance, params, normals, correspondence distance."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import open3d as o3d
import pytest

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import axis_angle_rotation, make_transform, rotation_error_deg, translation_error
from regbench.methods._open3d import ensure_normals, from_o3d, to_o3d
from regbench.methods.icp import PointToPlaneICP, PointToPointICP, unbounded_distance
from regbench.testing import asymmetric_fixture, parametrize_checks, pytest_params
from regbench.types import PointCloud

FACTORIES: dict[str, Callable[[], Any]] = {
    "icp": PointToPointICP,
    "icp-plane": PointToPlaneICP,
    "icp-plane-radius": lambda: PointToPlaneICP(normal_radius=0.05, normal_max_nn=20),
}
CHECKS = parametrize_checks(FACTORIES)
RNG = np.random.default_rng(0)


# check_registrar runs these same checks; running it here too would run the suite twice.
@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def _motion(deg: float = 8.0, shift: float = 0.03) -> np.ndarray:
    return make_transform(
        axis_angle_rotation(np.array([0.3, -1.0, 0.5]), np.radians(deg)), [shift, -shift, shift]
    )


# --- params ----------------------------------------------------------------------------------------


def test_params_recorded_verbatim() -> None:
    icp = PointToPointICP(max_correspondence_distance=0.05, max_iteration=50)
    assert icp.get_params() == {
        "max_correspondence_distance": 0.05,
        "max_iteration": 50,
        "relative_fitness": 1e-6,
        "relative_rmse": 1e-6,
    }
    plane = PointToPlaneICP(normal_radius=0.1)
    assert plane.get_params() == {
        "max_correspondence_distance": None,
        "max_iteration": 30,
        "relative_fitness": 1e-6,
        "relative_rmse": 1e-6,
        "normal_radius": 0.1,
        "normal_max_nn": 30,
    }
    assert PointToPlaneICP.param_defaults() == PointToPlaneICP().get_params()


def test_info() -> None:
    assert (PointToPointICP.name, PointToPlaneICP.name) == ("icp", "icp-plane")
    assert PointToPointICP.info.kind == PointToPlaneICP.info.kind == "local"
    assert PointToPlaneICP.info.needs_normals and not PointToPointICP.info.needs_normals


@pytest.mark.parametrize(
    "params",
    [
        {"max_iteration": 0},
        {"max_iteration": -3},
        {"max_iteration": 2.5},
        {"max_iteration": True},
        {"max_correspondence_distance": -0.1},
        {"max_correspondence_distance": 0.0},
        {"max_correspondence_distance": float("inf")},
        {"max_correspondence_distance": float("nan")},
        {"max_correspondence_distance": "far"},
        {"relative_fitness": -1e-6},
        {"relative_rmse": float("nan")},
        {"relative_rmse": "tight"},
    ],
    ids=repr,
)
@pytest.mark.parametrize("cls", [PointToPointICP, PointToPlaneICP])
def test_check_params_rejects(cls: type, params: dict[str, Any]) -> None:
    key = next(iter(params))
    with pytest.raises(ConfigError, match=key):
        cls(**params).check_params()


@pytest.mark.parametrize(
    "params",
    [{"normal_radius": -0.1}, {"normal_radius": 0.0}, {"normal_radius": float("inf")}, {"normal_max_nn": 2}],
    ids=repr,
)
def test_check_params_rejects_normal_params(params: dict[str, Any]) -> None:
    with pytest.raises(ConfigError, match=next(iter(params))):
        PointToPlaneICP(**params).check_params()


def test_check_params_accepts_edge_values() -> None:
    PointToPointICP(relative_fitness=0, relative_rmse=0.0, max_iteration=1).check_params()
    PointToPlaneICP(normal_max_nn=3, normal_radius=1e-3).check_params()


def test_register_checks_params_first() -> None:
    cloud = asymmetric_fixture(300)
    with pytest.raises(ConfigError, match="max_iteration"):
        PointToPointICP(max_iteration=0).register(cloud, cloud, init=np.eye(4), rng=RNG)


def test_rejects_a_non_rigid_init() -> None:
    cloud = asymmetric_fixture(300)
    with pytest.raises(InvalidInputError, match="init"):
        PointToPointICP().register(cloud, cloud, init=np.diag([1.0, 1.0, 1.1, 1.0]), rng=RNG)


# --- behaviour -------------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [PointToPointICP, PointToPlaneICP])
def test_convention_target_from_source(cls: type) -> None:
    """Same points moved by T: the estimate is T itself (not its inverse), to numerical precision."""
    source = asymmetric_fixture(3000, seed=4)
    T = _motion()
    target = source.transformed(T)
    result = cls(max_iteration=100).register(source, target, init=np.eye(4), rng=RNG)
    assert rotation_error_deg(result.T[:3, :3], T[:3, :3]) < 1e-4
    assert translation_error(result.T, T) < 1e-6


def test_result_fields_and_diagnostics() -> None:
    source = asymmetric_fixture(2000, seed=1)
    result = PointToPointICP().register(source, source.transformed(_motion()), init=np.eye(4), rng=RNG)
    assert result.converged is True and result.iterations is None
    d = result.diagnostics
    assert set(d) == {"fitness", "inlier_rmse", "n_correspondences", "max_correspondence_distance_used"}
    assert isinstance(d["n_correspondences"], int)
    # None = unbounded: every source point keeps its nearest neighbour.
    assert d["fitness"] == 1.0 and d["n_correspondences"] == len(source)


def test_bounded_distance_drops_far_pairs() -> None:
    source = asymmetric_fixture(2000, seed=1)
    far = PointCloud(
        source.points + [5.0, 0.0, 0.0]
    )  # a second, distant copy that only the unbounded run sees
    target = PointCloud(np.vstack([source.points[:1000], far.points]))
    bounded = PointToPointICP(max_correspondence_distance=0.02).register(
        source, target, init=np.eye(4), rng=RNG
    )
    assert bounded.diagnostics["max_correspondence_distance_used"] == 0.02
    assert 0.3 < bounded.diagnostics["fitness"] < 1.0
    unbounded = PointToPointICP().register(source, target, init=np.eye(4), rng=RNG)
    assert unbounded.diagnostics["fitness"] == 1.0


def test_unbounded_distance_exceeds_the_union_diagonal() -> None:
    source = asymmetric_fixture(500, seed=1)
    target = asymmetric_fixture(500, seed=2).transformed(make_transform(t=[3.0, 0.0, 0.0]))
    init = make_transform(t=[0.0, 2.0, 0.0])
    both = np.vstack([source.points + [0.0, 2.0, 0.0], target.points])
    diag = np.linalg.norm(both.max(axis=0) - both.min(axis=0))
    assert unbounded_distance(source, target, init) > diag


# --- normals ---------------------------------------------------------------------------------------


def test_plane_estimates_normals_when_absent() -> None:
    source = asymmetric_fixture(5000, seed=1).without_normals()
    T = _motion()
    target = asymmetric_fixture(5000, seed=2).transformed(T).without_normals()
    for icp in (PointToPlaneICP(), PointToPlaneICP(normal_radius=0.05)):
        result = icp.register(source, target, init=np.eye(4), rng=RNG)
        assert rotation_error_deg(result.T[:3, :3], T[:3, :3]) < 0.2
        assert translation_error(result.T, T) < 0.002


@pytest.mark.parametrize("radius", [None, 0.03])
def test_ensure_normals_estimates_unit_normals(radius: float | None) -> None:
    # Dense enough (≈1.4 cm spacing) that 30 neighbours stay on one face of the 5 cm plates.
    cloud = asymmetric_fixture(10_000, seed=3)
    pcd = to_o3d(cloud, with_normals=False)
    assert not pcd.has_normals()
    ensure_normals(pcd, radius=radius, max_nn=30)
    est = np.asarray(pcd.normals)
    np.testing.assert_allclose(np.linalg.norm(est, axis=1), 1.0, atol=1e-9)
    # Away from edges the PCA normal matches the analytic one up to sign.
    agree = np.abs(np.sum(est * cloud.normals, axis=1))
    assert np.median(agree) > 0.99 and np.mean(agree > 0.95) > 0.75


def test_plane_uses_the_targets_normals() -> None:
    """Given normals are used as they are: all-wrong normals change the result; estimated ones do not."""
    source = asymmetric_fixture(3000, seed=1)
    T = _motion()
    target = asymmetric_fixture(3000, seed=2).transformed(T)
    good = PointToPlaneICP().register(source, target, init=np.eye(4), rng=RNG).T
    wrong = PointCloud(target.points, normals=np.tile([0.0, 0.0, 1.0], (len(target), 1)))
    bad = PointToPlaneICP().register(source, wrong, init=np.eye(4), rng=RNG).T
    assert rotation_error_deg(good[:3, :3], T[:3, :3]) < 0.2
    assert rotation_error_deg(bad[:3, :3], T[:3, :3]) > 1.0


def test_to_and_from_o3d_copy() -> None:
    cloud = PointCloud(np.random.default_rng(0).random((10, 3)), normals=np.tile([0.0, 0.0, 1.0], (10, 1)))
    pcd = to_o3d(cloud)
    np.asarray(pcd.points)[0] = 7.0  # an Open3D-side edit must not reach the (read-only) PointCloud
    assert cloud.points[0, 0] != 7.0
    assert not to_o3d(cloud, with_normals=False).has_normals()
    back = from_o3d(to_o3d(cloud))
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.normals, cloud.normals)
    assert back.colors is None
    assert from_o3d(o3d.geometry.PointCloud()).points.shape == (0, 3)


@pytest.mark.parametrize(
    "params, message",
    [
        ({"max_correspondence_distance": float("inf")}, "expected a finite number, got inf"),
        ({"relative_fitness": -1e-6}, "expected a finite number ≥ 0, got -1e-06"),
        ({"relative_rmse": float("nan")}, "expected a finite number ≥ 0, got nan"),
        ({"relative_fitness": True}, "expected a finite number ≥ 0, got True"),
    ],
)
def test_the_shared_parameter_checks_name_the_parameter(params: dict, message: str) -> None:
    """registrar.require_finite / require_non_negative, which icp, icp-color and the peers share."""
    with pytest.raises(ConfigError, match=f"parameter {next(iter(params))}: {message}") as err:
        PointToPointICP(**params).check_params()
    if "inf" in message:
        assert err.value.hint == "use None for unbounded"
