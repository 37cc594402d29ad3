"""Iterative Closest Point, point-to-point (``icp``) and point-to-plane (``icp-plane``), Open3D backend.

See docs/algorithms.md §1. Both wrap ``open3d.pipelines.registration.registration_icp``; Open3D already uses
our convention (its ``transformation`` maps source → target), so no conversion is needed.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import open3d as o3d

from regbench.errors import ConfigError
from regbench.geometry import as_rigid_transform, transform_points
from regbench.methods._open3d import as_transform, ensure_normals, to_o3d
from regbench.registrar import (
    Registrar,
    RegistrarInfo,
    require_finite,
    require_non_negative,
    require_positive,
    require_registrable,
)
from regbench.types import PointCloud, Result

_reg = o3d.pipelines.registration


def unbounded_distance(source: PointCloud, target: PointCloud, init: np.ndarray) -> float:
    """A correspondence distance (metres) that never rejects a nearest neighbour during the ICP run.

    At ``init`` every nearest-neighbour distance is at most the diagonal D of the union of the bounding
    boxes of the init-posed source and the target. Point-to-point ICP with all pairs never increases the
    sum of squared NN distances (Besl & McKay), so no single distance ever exceeds sqrt(N)·D (for
    point-to-plane this is a generous margin, not a proof). Open3D's search is k-NN then a radius filter,
    so a large radius costs nothing (measured: the same time at 0.05 m and 1e6 m).
    """
    moved = transform_points(init, source.points)
    both = np.vstack([moved, target.points])
    diag = float(np.linalg.norm(both.max(axis=0) - both.min(axis=0)))
    return (math.sqrt(len(source)) + 1.0) * max(diag, 1e-9)


class _OpenThreeDICP(Registrar):
    """Shared parameters, validation and the Open3D call; subclasses choose the estimation method."""

    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_init=True)
    # Open3D's "relative_rmse" is an absolute change of the inlier RMSE, i.e. a length in metres.
    length_params: ClassVar[tuple[str, ...]] = ("max_correspondence_distance", "relative_rmse")

    max_correspondence_distance: float | None
    max_iteration: int
    relative_fitness: float
    relative_rmse: float

    def check_params(self) -> None:
        """Raise ConfigError for a non-positive distance or iteration count, or negative tolerances."""
        require_positive(self.max_correspondence_distance, "max_correspondence_distance", allow_none=True)
        require_finite(
            self.max_correspondence_distance, "max_correspondence_distance", hint="use None for unbounded"
        )
        require_positive(self.max_iteration, "max_iteration", integer=True)
        require_non_negative(self.relative_fitness, "relative_fitness")
        require_non_negative(self.relative_rmse, "relative_rmse")

    def _estimation(self) -> _reg.TransformationEstimation:
        raise NotImplementedError

    def _target_o3d(self, target: PointCloud) -> o3d.geometry.PointCloud:
        return to_o3d(target, with_normals=False)

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Refine ``init`` (4×4, target ← source) by ICP; ``rng`` is unused (ICP is deterministic).

        Returns the 4×4 float64 estimate. Diagnostics: Open3D's ``fitness`` (share of source points with
        a correspondence), ``inlier_rmse`` (metres), ``n_correspondences`` and the distance actually used.
        """
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        T0 = as_rigid_transform(init, "init")
        distance = self.max_correspondence_distance
        if distance is None:
            distance = unbounded_distance(source, target, T0)
        criteria = _reg.ICPConvergenceCriteria(
            relative_fitness=float(self.relative_fitness),
            relative_rmse=float(self.relative_rmse),
            max_iteration=int(self.max_iteration),
        )
        result = _reg.registration_icp(
            to_o3d(source, with_normals=False),
            self._target_o3d(target),
            float(distance),
            T0,
            self._estimation(),
            criteria,
        )
        # Open3D does not report whether it stopped on the criteria or on max_iteration, nor how many
        # iterations it ran, so the flag is always True and the count unknown.
        return Result(
            T=as_transform(result.transformation),
            converged=True,
            iterations=None,
            diagnostics={
                "fitness": float(result.fitness),
                "inlier_rmse": float(result.inlier_rmse),
                "n_correspondences": len(result.correspondence_set),
                "max_correspondence_distance_used": float(distance),
            },
        )


class PointToPointICP(_OpenThreeDICP):
    """Point-to-point ICP (Besl & McKay), Open3D ``TransformationEstimationPointToPoint`` without scaling.

    Args:
        max_correspondence_distance: metres; pairs farther apart are dropped. ``None`` (default) keeps every
            nearest neighbour, the PyTorch3D / Surfside semantics.
        max_iteration: iteration cap (Open3D default 30; PyTorch3D / Surfside use 100).
        relative_fitness, relative_rmse: stop when both fitness and inlier RMSE change by less than these
            between iterations (Open3D compares absolute differences despite the names).
    """

    name: ClassVar[str] = "icp"

    def __init__(
        self,
        *,
        max_correspondence_distance: float | None = None,
        max_iteration: int = 30,
        relative_fitness: float = 1e-6,
        relative_rmse: float = 1e-6,
    ) -> None:
        self.max_correspondence_distance = max_correspondence_distance
        self.max_iteration = max_iteration
        self.relative_fitness = relative_fitness
        self.relative_rmse = relative_rmse

    def _estimation(self) -> _reg.TransformationEstimation:
        return _reg.TransformationEstimationPointToPoint(with_scaling=False)


class PointToPlaneICP(_OpenThreeDICP):
    """Point-to-plane ICP (Chen & Medioni), Open3D ``TransformationEstimationPointToPlane``.

    Uses the target's normals when it has them; otherwise estimates them by PCA over a hybrid
    neighbourhood (``normal_radius`` metres, at most ``normal_max_nn`` points), or over the
    ``normal_max_nn`` nearest neighbours when ``normal_radius`` is None. The other parameters are those of
    :class:`PointToPointICP`.
    """

    name: ClassVar[str] = "icp-plane"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_init=True, needs_normals=True)
    length_params: ClassVar[tuple[str, ...]] = (
        "max_correspondence_distance",
        "relative_rmse",
        "normal_radius",
    )

    def __init__(
        self,
        *,
        max_correspondence_distance: float | None = None,
        max_iteration: int = 30,
        relative_fitness: float = 1e-6,
        relative_rmse: float = 1e-6,
        normal_radius: float | None = None,
        normal_max_nn: int = 30,
    ) -> None:
        self.max_correspondence_distance = max_correspondence_distance
        self.max_iteration = max_iteration
        self.relative_fitness = relative_fitness
        self.relative_rmse = relative_rmse
        self.normal_radius = normal_radius
        self.normal_max_nn = normal_max_nn

    def check_params(self) -> None:
        """As for point-to-point, plus a positive normal radius and at least 3 normal neighbours."""
        super().check_params()
        require_positive(self.normal_radius, "normal_radius", allow_none=True)
        require_finite(self.normal_radius, "normal_radius", hint="use None for unbounded")
        require_positive(self.normal_max_nn, "normal_max_nn", integer=True)
        if self.normal_max_nn < 3:  # a plane fit needs three points
            raise ConfigError(f"parameter normal_max_nn: expected an integer ≥ 3, got {self.normal_max_nn!r}")

    def _estimation(self) -> _reg.TransformationEstimation:
        return _reg.TransformationEstimationPointToPlane()

    def _target_o3d(self, target: PointCloud) -> o3d.geometry.PointCloud:
        pcd = to_o3d(target, with_normals=True)
        ensure_normals(pcd, radius=self.normal_radius, max_nn=self.normal_max_nn)
        return pcd
