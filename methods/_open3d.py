"""numpy ↔ Open3D conversion helpers shared by the Open3D-backed registrars.

Open3D copies data in and out of its own buffers, so nothing here can alias (or mutate) a
:class:`~regbench.types.PointCloud`'s read-only arrays.
"""

from __future__ import annotations

import os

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
