"""numpy ↔ Open3D conversion helpers shared by the Open3D-backed registrars.

Open3D copies data in and out of its own buffers, so nothing here can alias (or mutate) a
:class:`~regbench.types.PointCloud`'s read-only arrays.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from regbench.types import PointCloud

# The harness fixes the run's thread count in OMP_NUM_THREADS before registrars are imported; Open3D's own
# pool is sized separately, so apply it here too.
if os.environ.get("OMP_NUM_THREADS", "").isdigit():
    o3d.utility.set_max_threads(int(os.environ["OMP_NUM_THREADS"]))


def _vector3d(a: np.ndarray) -> o3d.utility.Vector3dVector:
    # Vector3dVector refuses read-only arrays (PointCloud's are), so hand it a private contiguous copy.
    return o3d.utility.Vector3dVector(np.array(a, dtype=np.float64, order="C", copy=True))


def to_o3d(
    cloud: PointCloud, *, with_normals: bool = True, with_colors: bool = False
) -> o3d.geometry.PointCloud:
    """An Open3D copy of ``cloud``: points (N,3) in metres, plus normals / colours where asked and present."""
    pcd = o3d.geometry.PointCloud()
    pcd.points = _vector3d(cloud.points)
    if with_normals and cloud.normals is not None:
        pcd.normals = _vector3d(cloud.normals)
    if with_colors and cloud.colors is not None:
        pcd.colors = _vector3d(cloud.colors)
    return pcd


def from_o3d(pcd: o3d.geometry.PointCloud) -> PointCloud:
    """A :class:`PointCloud` copy of an Open3D cloud (points, and normals / colours when it has them)."""
    points = np.asarray(pcd.points, dtype=np.float64)
    normals = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
    colors = np.asarray(pcd.colors, dtype=np.float64) if pcd.has_colors() else None
    return PointCloud(points, normals=normals, colors=colors)


def normal_search_param(radius: float | None, max_nn: int) -> o3d.geometry.KDTreeSearchParam:
    """Hybrid (radius ≤ ``radius`` metres, ≤ ``max_nn``) neighbourhood, or plain k-NN when radius is None."""
    if radius is None:
        return o3d.geometry.KDTreeSearchParamKNN(knn=max_nn)
    return o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)


def ensure_normals(pcd: o3d.geometry.PointCloud, *, radius: float | None, max_nn: int) -> None:
    """Estimate normals in place by local PCA when ``pcd`` has none (their sign stays arbitrary)."""
    if not pcd.has_normals():
        pcd.estimate_normals(search_param=normal_search_param(radius, max_nn))


def as_transform(matrix: np.ndarray) -> np.ndarray:
    """A fresh, writeable (4,4) float64 copy of a transform handed out by Open3D."""
    return np.array(matrix, dtype=np.float64, copy=True).reshape(4, 4)


@dataclass(frozen=True)
class ColoredICPOutcome:
    """What :func:`colored_icp` ends with.

    Attributes:
        T: (4, 4) float64 estimate, target ← source (the last completed level's, else ``init``).
        fitness, inlier_rmse, n_correspondences: Open3D's figures of the last completed level (0 if none).
        levels_run: levels completed.
        converged: False when a level diverged (lost every correspondence) and T is the previous level's.
    """

    T: np.ndarray
    fitness: float
    inlier_rmse: float
    n_correspondences: int
    levels_run: int
    converged: bool


def colored_icp(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    init: np.ndarray,
    radii: Sequence[float],
    iterations: Sequence[int],
    *,
    normal_factor: float = 2.0,
    normal_max_nn: int = 30,
    lambda_geometric: float = 0.968,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
) -> ColoredICPOutcome:
    """Multi-scale coloured ICP (Park et al. 2017) as Open3D's tutorial runs it (docs/algorithms.md §1.4).

    Coarse to fine, level k voxel-downsamples both coloured clouds with radius r = ``radii[k]`` (metres),
    estimates normals (hybrid radius ``normal_factor`` · r, ≤ ``normal_max_nn``) and runs at most
    ``iterations[k]`` coloured-ICP iterations with correspondence distance r from the previous level's T.
    A level with fewer than 3 points is skipped; one that loses every correspondence stops the schedule.
    """
    reg = o3d.pipelines.registration
    estimation = reg.TransformationEstimationForColoredICP(lambda_geometric=float(lambda_geometric))
    T = as_transform(init)
    result = None
    levels_run, converged = 0, True
    for radius, max_iteration in zip(radii, iterations, strict=True):
        radius = float(radius)
        src_down, tgt_down = source.voxel_down_sample(radius), target.voxel_down_sample(radius)
        if len(src_down.points) < 3 or len(tgt_down.points) < 3:
            continue  # the voxel is coarser than the cloud: nothing to align at this level
        for down in (src_down, tgt_down):
            down.estimate_normals(normal_search_param(float(normal_factor) * radius, int(normal_max_nn)))
        criteria = reg.ICPConvergenceCriteria(
            relative_fitness=float(relative_fitness),
            relative_rmse=float(relative_rmse),
            max_iteration=int(max_iteration),
        )
        try:
            level = reg.registration_colored_icp(src_down, tgt_down, radius, T, estimation, criteria)
        except RuntimeError as exc:  # Open3D raises when an iterate has lost every correspondence
            if "correspondence" not in str(exc).lower():
                raise
            level = None
        if level is None or level.fitness == 0.0:
            # The level diverged (on noisy single-frame depth the photometric Gauss-Newton step can jump
            # far away): keep the previous level's estimate and say so, rather than report it.
            converged = False
            break
        result, T = level, as_transform(level.transformation)
        levels_run += 1
    return ColoredICPOutcome(
        T=as_transform(T),
        fitness=float(result.fitness) if result is not None else 0.0,
        inlier_rmse=float(result.inlier_rmse) if result is not None else 0.0,
        n_correspondences=len(result.correspondence_set) if result is not None else 0,
        levels_run=levels_run,
        converged=converged,
    )
