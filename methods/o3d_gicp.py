"""Open3D's Generalized ICP (``o3d-gicp``): ``open3d.pipelines.registration.registration_generalized_icp``.

See docs/algorithms.md §1.5. The same method as ``gicp`` (small_gicp) from another implementation, always
available since Open3D is a core dependency. Each point's normal is estimated here over its
``num_neighbors`` nearest neighbours (the input's normals are not used), and Open3D turns it into the
plane-like covariance R·diag(ε, 1, 1)·Rᵀ of Segal et al. — exactly what Open3D does itself with 20
neighbours when a cloud has no normals, but with the neighbourhood a recorded parameter. (Covariances
handed to Open3D ready-made are used raw, without ε: raw k-NN covariances of a sampled surface are
singular and the solve returns NaN, measured on the conformance fixture.) Open3D's ``transformation``
maps source → target, our convention. Its thread pool is the run's ``--threads``
(regbench.harness.spec.threads sizes it).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import open3d as o3d

from regbench.errors import ConfigError
from regbench.geometry import as_rigid_transform
from regbench.methods._open3d import as_transform, to_o3d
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


class OpenThreeDGICP(Registrar):
    """Generalized ICP (Segal et al. 2009), Open3D ``TransformationEstimationForGeneralizedICP``.

    Args:
        max_correspondence_distance: matches farther apart than this (metres) are dropped; Open3D has no
            default, so this takes small_gicp's (1.0 m), as ``gicp`` does.
        max_iteration, relative_fitness, relative_rmse: Open3D's ICP criteria (its defaults 30, 1e-6,
            1e-6; the two tolerances are absolute changes, the RMSE one in metres).
        epsilon: the smallest eigenvalue of each plane-like covariance, relative to the others (Open3D's
            default 1e-3; Segal et al.'s ε).
        num_neighbors: neighbours of each point's normal, hence its covariance (20, Open3D's own choice
            and small_gicp's).
    """

    name: ClassVar[str] = "o3d-gicp"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_init=True)
    length_params: ClassVar[tuple[str, ...]] = ("max_correspondence_distance", "relative_rmse")

    def __init__(
        self,
        *,
        max_correspondence_distance: float = 1.0,
        max_iteration: int = 30,
        relative_fitness: float = 1e-6,
        relative_rmse: float = 1e-6,
        epsilon: float = 1e-3,
        num_neighbors: int = 20,
    ) -> None:
        self.max_correspondence_distance = max_correspondence_distance
        self.max_iteration = max_iteration
        self.relative_fitness = relative_fitness
        self.relative_rmse = relative_rmse
        self.epsilon = epsilon
        self.num_neighbors = num_neighbors

    def check_params(self) -> None:
        """Raise ConfigError for a non-positive distance, ε or count, or negative tolerances."""
        require_positive(self.max_correspondence_distance, "max_correspondence_distance")
        require_finite(self.max_correspondence_distance, "max_correspondence_distance")
        require_positive(self.max_iteration, "max_iteration", integer=True)
        require_non_negative(self.relative_fitness, "relative_fitness")
        require_non_negative(self.relative_rmse, "relative_rmse")
        require_positive(self.epsilon, "epsilon")
        require_finite(self.epsilon, "epsilon")
        require_positive(self.num_neighbors, "num_neighbors", integer=True)
        if self.num_neighbors < 3:  # a covariance needs three points
            raise ConfigError(f"parameter num_neighbors: expected an integer ≥ 3, got {self.num_neighbors!r}")

    def _cloud(self, cloud: PointCloud) -> o3d.geometry.PointCloud:
        pcd = to_o3d(cloud, with_normals=False)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(self.num_neighbors)))
        return pcd

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Refine ``init`` (4×4, target ← source); ``rng`` is unused (the method is deterministic).

        Diagnostics: Open3D's ``fitness`` (share of source points matched), ``inlier_rmse`` (metres) and
        ``n_correspondences``. Open3D reports neither convergence nor the iteration count.
        """
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        T0 = as_rigid_transform(init, "init")
        result = _reg.registration_generalized_icp(
            self._cloud(source),
            self._cloud(target),
            float(self.max_correspondence_distance),
            T0,
            _reg.TransformationEstimationForGeneralizedICP(epsilon=float(self.epsilon)),
            _reg.ICPConvergenceCriteria(
                relative_fitness=float(self.relative_fitness),
                relative_rmse=float(self.relative_rmse),
                max_iteration=int(self.max_iteration),
            ),
        )
        return Result(
            T=as_transform(result.transformation),
            converged=True,
            iterations=None,
            diagnostics={
                "fitness": float(result.fitness),
                "inlier_rmse": float(result.inlier_rmse),
                "n_correspondences": len(result.correspondence_set),
            },
        )
