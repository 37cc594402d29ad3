"""Voxel downsampling, normals and FPFH features as Open3D's global-registration recipe computes them.

Every distance is a multiple of the voxel size ``v`` (docs/algorithms.md §5.1): normals over a hybrid
neighbourhood of radius ``normal_factor·v`` (≤ ``normal_max_nn`` points), FPFH over ``feature_factor·v``
(≤ ``feature_max_nn`` points).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import open3d as o3d

from regbench.errors import InvalidInputError
from regbench.methods._open3d import to_o3d
from regbench.types import PointCloud

_reg = o3d.pipelines.registration


@dataclass(frozen=True)
class FeatureRecipe:
    """How clouds are reduced to FPFH features; lengths in metres (``voxel``) or multiples of it."""

    voxel: float
    normal_factor: float = 2.0
    normal_max_nn: int = 30
    feature_factor: float = 5.0
    feature_max_nn: int = 100


@dataclass
class Features:
    """A voxel-downsampled cloud (with normals) and its (33, N') FPFH features."""

    cloud: o3d.geometry.PointCloud
    fpfh: _reg.Feature

    def __len__(self) -> int:
        return len(self.cloud.points)


def compute_features(cloud: PointCloud, recipe: FeatureRecipe, role: str) -> Features:
    """Downsample ``cloud`` to ``recipe.voxel``, estimate normals, compute FPFH (Open3D's C++ code).

    Normals of the input are not used: they are re-estimated on the downsampled cloud, as the recipe does.
    Raises InvalidInputError naming ``role`` when fewer than 3 points survive downsampling.
    """
    down = to_o3d(cloud, with_normals=False).voxel_down_sample(recipe.voxel)
    if len(down.points) < 3:
        raise InvalidInputError(
            f"{role}: only {len(down.points)} points remain after voxel downsampling at {recipe.voxel} m",
            hint="use a smaller voxel_size",
        )
    down.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(
            radius=recipe.normal_factor * recipe.voxel, max_nn=recipe.normal_max_nn
        )
    )
    fpfh = _reg.compute_fpfh_feature(
        down,
        o3d.geometry.KDTreeSearchParamHybrid(
            radius=recipe.feature_factor * recipe.voxel, max_nn=recipe.feature_max_nn
        ),
    )
    return Features(down, fpfh)


def seed_open3d(seed: int) -> None:
    """Seed Open3D's global random engine (RANSAC sampling, FGR tuples) right before a call."""
    o3d.utility.random.seed(int(seed))


@contextmanager
def open3d_threads(n: int | None) -> Iterator[None]:
    """Run the body with Open3D limited to ``n`` threads (``None``: leave it), then restore."""
    if n is None:
        yield
        return
    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(int(n))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(previous)
