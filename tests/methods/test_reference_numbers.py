"""ICP against published reference numbers on real data (docs/data-sources.md §1, §6, §A).

The data live beside the checkout, in ``../shared/data``; each test skips with a reason when it is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.io.clouds import read_cloud
from regbench.geometry import make_transform, nearest_rotation, transform_points
from regbench.methods.icp import PointToPointICP
from regbench.metrics import hit_rate_and_inlier_rmse
from regbench.types import PointCloud

from ..conftest import shared

# Open3D ICP tutorial (docs/data-sources.md §A): threshold, initial pose and the point-to-plane result,
# verbatim.
TAU = 0.02
TRANS_INIT = np.array(
    [
        [0.862, 0.011, -0.507, 0.5],
        [-0.139, 0.967, -0.215, 0.7],
        [0.487, 0.255, 0.835, -1.4],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
T_P2L = np.array(
    [
        [0.84023324, 0.00618369, -0.54244126, 0.64720943],
        [-0.14752342, 0.96523919, -0.21724508, 0.81018928],
        [0.52132423, 0.26174429, 0.81182576, -1.48366001],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

# PCL test_registration.cpp, TEST (PCL, IterativeClosestPoint): rows 0-2 of bun0 → bun4
# (docs/data-sources.md §6).
PCL_EXPECTED = np.array(
    [
        [0.8806, 0.036481287330389023, -0.4724, 0.03453],
        [-0.02354, 0.9992, 0.03326, -0.001519],
        [0.4732, -0.01817, 0.8808, 0.04116],
    ]
)
PCL_TOL = np.full((3, 4), 1e-3)
PCL_TOL[0, 1] = 1e-2


def _require(*relative: str) -> list[Path]:
    return [shared(r) for r in relative]


@pytest.fixture(scope="module")
def tutorial_pair() -> tuple[np.ndarray, np.ndarray]:
    """(source, target) points: cloud_bin_0 stand-in (the aligned source un-aligned by inv(T_p2l)), bin_1."""
    src_path, tgt_path = _require(
        "open3d-livingroom1-icp/aligned_npy/source_points_cloud_bin.npy",
        "open3d-livingroom1-icp/aligned_npy/target_points_cloud_bin.npy",
    )
    source = transform_points(np.linalg.inv(T_P2L), np.load(src_path).astype(np.float64))
    return source, np.load(tgt_path).astype(np.float64)


def test_tutorial_initial_alignment(tutorial_pair: tuple[np.ndarray, np.ndarray]) -> None:
    source, target = tutorial_pair
    fitness, rmse = hit_rate_and_inlier_rmse(source, target, TRANS_INIT, TAU)
    assert fitness == pytest.approx(0.17401, abs=0.003)
    assert rmse == pytest.approx(0.011797, abs=0.0002)


@pytest.mark.slow  # 192k × 132k points, 30 iterations: several seconds on 2 cores
def test_tutorial_point_to_point(tutorial_pair: tuple[np.ndarray, np.ndarray]) -> None:
    source, target = tutorial_pair
    # The tutorial's trans_init is rounded to 3 decimals (RᵀR − I ≈ 7e-4), which the registrar rejects as
    # non-rigid; start from the nearest rigid transform instead (Open3D would carry the skew along).
    init = make_transform(nearest_rotation(TRANS_INIT[:3, :3]), TRANS_INIT[:3, 3])
    icp = PointToPointICP(max_correspondence_distance=TAU, max_iteration=30)
    result = icp.register(PointCloud(source), PointCloud(target), init=init, rng=np.random.default_rng(0))
    fitness, rmse = hit_rate_and_inlier_rmse(source, target, result.T, TAU)
    assert fitness == pytest.approx(0.37112, abs=0.003)
    assert rmse == pytest.approx(0.007762, abs=0.0002)
    # Open3D's own evaluation of the same estimate agrees with ours.
    assert result.diagnostics["fitness"] == pytest.approx(fitness, abs=1e-4)
    assert result.diagnostics["inlier_rmse"] == pytest.approx(rmse, abs=1e-6)


def test_pcl_bunny_point_to_point() -> None:
    bun0, bun4 = _require("pcl-bunny-pcd/bun0.pcd", "pcl-bunny-pcd/bun4.pcd")
    source, target = read_cloud(bun0), read_cloud(bun4)  # regbench's own PCD reader
    assert (len(source), len(target)) == (397, 361)
    icp = PointToPointICP(max_correspondence_distance=0.05, max_iteration=50)
    T = icp.register(source, target, init=np.eye(4), rng=np.random.default_rng(0)).T
    # With Open3D's default 1e-6 stopping criteria this lands ≈ 2.7e-4 from PCL's matrix (4e-5 when all 50
    # iterations run), inside PCL's own ±1e-3.
    err = np.abs(T[:3] - PCL_EXPECTED)
    assert np.all(err <= PCL_TOL), f"entry errors vs PCL:\n{err}"
