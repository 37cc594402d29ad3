"""FRR: FPFH + RANSAC (``frr``), optionally refined by ICP on the full clouds (``frr-icp``).

Both wrap Open3D's C++ pipeline (``registration_ransac_based_on_feature_matching``) with every setting
recorded (docs/algorithms.md §5.4). Presets:

* ``@tutorial`` (the defaults): Open3D's current recipe — mutual filter, ``ransac_n`` 3, criteria
  (1e5 iterations, confidence 0.999), point-to-plane refinement.
* ``@tof-seed``: the ToF seed code's — no mutual filter, ``ransac_n`` 4, point-to-point refinement, and
  the old-API criteria ``RANSACConvergenceCriteria(4000000, 500)``. Open3D 0.20 reads those as
  ``max_iteration=4e6`` with the confidence clamped to 1.0 (no early stop), so the preset records exactly
  that: ``max_iteration=4000000, confidence=1.0``.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np
import open3d as o3d

from regbench.errors import ConfigError
from regbench.methods._features import compute_features, open3d_threads, seed_open3d
from regbench.methods._global import FEATURE_DEFAULTS, FeatureRegistrar
from regbench.methods._open3d import as_transform
from regbench.methods.icp import PointToPlaneICP, PointToPointICP
from regbench.registrar import Preset, RegistrarInfo, require_positive
from regbench.types import PointCloud, Result

_reg = o3d.pipelines.registration

#: Old Open3D criteria (max_iteration, max_validation) and how Open3D 0.20 reads them.
LEGACY_TOF_CRITERIA = {
    "written": (4_000_000, 500),
    "read_as": {"max_iteration": 4_000_000, "confidence": 1.0},
}

_TOF_SEED = {"mutual_filter": False, "ransac_n": 4, "max_iteration": 4_000_000, "confidence": 1.0}


class FPFHRansac(FeatureRegistrar):
    """FPFH features + RANSAC on feature correspondences (Open3D), from any initial pose.

    Args:
        voxel_size: voxel ``v`` in metres; every other distance is a multiple of it.
        normal_factor, normal_max_nn: normals over radius ``normal_factor·v``, ≤ ``normal_max_nn`` points.
        feature_factor, feature_max_nn: FPFH over radius ``feature_factor·v``, ≤ ``feature_max_nn`` points.
        distance_factor: RANSAC inlier distance, ``distance_factor·v`` (1.5v).
        mutual_filter: keep only mutual nearest neighbours in feature space.
        ransac_n: correspondences per hypothesis.
        edge_length: edge-length checker similarity (0.9).
        max_iteration, confidence: RANSAC convergence criteria.
        seed: Open3D random seed; ``None`` draws one from the job's rng (recorded in diagnostics).
        ransac_threads: threads for the RANSAC search. Open3D's parallel RANSAC is not reproducible from
            run to run even with a fixed seed (measured here: 1 of 6 identical calls differed by 0.14 at
            2 threads), so the default is 1, which is; ``None`` uses the run's thread count.
    """

    name: ClassVar[str] = "frr"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="global", needs_init=False)
    presets: ClassVar[dict[str, Preset]] = {
        "tutorial": Preset(
            {}, doc="Open3D's current recipe (the defaults): mutual filter, ransac_n 3, (1e5, 0.999)"
        ),
        "tof-seed": Preset(
            dict(_TOF_SEED),
            doc="the ToF seed code: no mutual filter, ransac_n 4, old criteria (4e6, 500) = 4e6 iterations, "
            "confidence clamped to 1.0",
        ),
    }

    def __init__(
        self,
        *,
        voxel_size: float = FEATURE_DEFAULTS["voxel_size"],
        normal_factor: float = FEATURE_DEFAULTS["normal_factor"],
        normal_max_nn: int = FEATURE_DEFAULTS["normal_max_nn"],
        feature_factor: float = FEATURE_DEFAULTS["feature_factor"],
        feature_max_nn: int = FEATURE_DEFAULTS["feature_max_nn"],
        distance_factor: float = 1.5,
        mutual_filter: bool = True,
        ransac_n: int = 3,
        edge_length: float = 0.9,
        max_iteration: int = 100_000,
        confidence: float = 0.999,
        seed: int | None = None,
        ransac_threads: int | None = 1,
    ) -> None:
        self.voxel_size = voxel_size
        self.normal_factor = normal_factor
        self.normal_max_nn = normal_max_nn
        self.feature_factor = feature_factor
        self.feature_max_nn = feature_max_nn
        self.distance_factor = distance_factor
        self.mutual_filter = mutual_filter
        self.ransac_n = ransac_n
        self.edge_length = edge_length
        self.max_iteration = max_iteration
        self.confidence = confidence
        self.seed = seed
        self.ransac_threads = ransac_threads

    def check_params(self) -> None:
        super().check_params()
        require_positive(self.distance_factor, "distance_factor")
        require_positive(self.ransac_threads, "ransac_threads", allow_none=True, integer=True)
        require_positive(self.max_iteration, "max_iteration", integer=True)
        if isinstance(self.ransac_n, bool) or not isinstance(self.ransac_n, int) or self.ransac_n < 3:
            raise ConfigError(f"parameter ransac_n: expected an integer ≥ 3, got {self.ransac_n!r}")
        if not 0.0 < self.edge_length <= 1.0:
            raise ConfigError(
                f"parameter edge_length: expected a similarity in (0, 1], got {self.edge_length!r}"
            )
        if not 0.0 < self.confidence <= 1.0:
            raise ConfigError(
                f"parameter confidence: expected a probability in (0, 1], got {self.confidence!r}"
            )

    def criteria(self) -> _reg.RANSACConvergenceCriteria:
        return _reg.RANSACConvergenceCriteria(int(self.max_iteration), float(self.confidence))

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Global estimate (4×4, target ← source); ``init`` is not used (the method needs none)."""
        self._check_inputs(source, target)
        recipe = self.recipe()
        t0 = time.perf_counter()
        src, tgt = compute_features(source, recipe, "source"), compute_features(target, recipe, "target")
        t1 = time.perf_counter()
        distance = self.distance_factor * recipe.voxel
        seed = self._seed(rng)
        with open3d_threads(self.ransac_threads):
            seed_open3d(seed)
            result = _reg.registration_ransac_based_on_feature_matching(
                src.cloud,
                tgt.cloud,
                src.fpfh,
                tgt.fpfh,
                bool(self.mutual_filter),
                distance,
                _reg.TransformationEstimationPointToPoint(False),
                int(self.ransac_n),
                [
                    _reg.CorrespondenceCheckerBasedOnEdgeLength(float(self.edge_length)),
                    _reg.CorrespondenceCheckerBasedOnDistance(distance),
                ],
                self.criteria(),
            )
        t2 = time.perf_counter()
        return Result(
            T=as_transform(result.transformation),
            converged=len(result.correspondence_set) >= 3,
            diagnostics={
                "seed": seed,
                "fitness": float(result.fitness),
                "inlier_rmse": float(result.inlier_rmse),
                "n_inliers": len(result.correspondence_set),
                "n_source_down": len(src),
                "n_target_down": len(tgt),
            },
            stage_times={"features": t1 - t0, "ransac": t2 - t1},
        )


class FPFHRansacICP(FPFHRansac):
    """FRR followed by ICP on the full clouds from the RANSAC pose (threshold ``icp_distance_factor·v``).

    Equal to the chain ``frr+icp`` (or ``frr+icp-plane``) with the same settings: the refinement is the
    ``icp`` / ``icp-plane`` registrar itself. Extra args:
        icp_method: ``point-to-plane`` (tutorial) or ``point-to-point`` (ToF seed).
        icp_distance_factor: ICP correspondence distance, ``icp_distance_factor·v`` (0.4v).
        icp_max_iteration: ICP iteration cap (Open3D default 30).
    Point-to-plane estimates the full target's normals over radius ``normal_factor·v`` when it has none.
    """

    name: ClassVar[str] = "frr-icp"
    presets: ClassVar[dict[str, Preset]] = {
        "tutorial": Preset({}, doc="Open3D's current recipe (the defaults), point-to-plane refinement"),
        "tof-seed": Preset(
            {**_TOF_SEED, "icp_method": "point-to-point"},
            doc="the ToF seed code: no mutual filter, ransac_n 4, criteria (4e6, 500) read as 4e6 iterations "
            "with confidence 1.0, point-to-point refinement",
        ),
    }

    def __init__(
        self,
        *,
        voxel_size: float = FEATURE_DEFAULTS["voxel_size"],
        normal_factor: float = FEATURE_DEFAULTS["normal_factor"],
        normal_max_nn: int = FEATURE_DEFAULTS["normal_max_nn"],
        feature_factor: float = FEATURE_DEFAULTS["feature_factor"],
        feature_max_nn: int = FEATURE_DEFAULTS["feature_max_nn"],
        distance_factor: float = 1.5,
        mutual_filter: bool = True,
        ransac_n: int = 3,
        edge_length: float = 0.9,
        max_iteration: int = 100_000,
        confidence: float = 0.999,
        seed: int | None = None,
        ransac_threads: int | None = 1,
        icp_method: str = "point-to-plane",
        icp_distance_factor: float = 0.4,
        icp_max_iteration: int = 30,
    ) -> None:
        super().__init__(
            voxel_size=voxel_size,
            normal_factor=normal_factor,
            normal_max_nn=normal_max_nn,
            feature_factor=feature_factor,
            feature_max_nn=feature_max_nn,
            distance_factor=distance_factor,
            mutual_filter=mutual_filter,
            ransac_n=ransac_n,
            edge_length=edge_length,
            max_iteration=max_iteration,
            confidence=confidence,
            seed=seed,
            ransac_threads=ransac_threads,
        )
        self.icp_method = icp_method
        self.icp_distance_factor = icp_distance_factor
        self.icp_max_iteration = icp_max_iteration

    def check_params(self) -> None:
        super().check_params()
        if self.icp_method not in ("point-to-plane", "point-to-point"):
            raise ConfigError(
                f"parameter icp_method: expected point-to-plane or point-to-point, got {self.icp_method!r}"
            )
        require_positive(self.icp_distance_factor, "icp_distance_factor")
        require_positive(self.icp_max_iteration, "icp_max_iteration", integer=True)

    def refinement(self) -> PointToPointICP | PointToPlaneICP:
        """The ICP registrar that refines the RANSAC pose; the chain ``frr+icp`` uses the same one."""
        common: dict[str, Any] = {
            "max_correspondence_distance": self.icp_distance_factor * self.voxel_size,
            "max_iteration": self.icp_max_iteration,
        }
        if self.icp_method == "point-to-point":
            return PointToPointICP(**common)
        return PointToPlaneICP(
            **common, normal_radius=self.normal_factor * self.voxel_size, normal_max_nn=self.normal_max_nn
        )

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        coarse = super().register(source, target, init=init, rng=rng)
        t0 = time.perf_counter()
        fine = self.refinement().register(source, target, init=coarse.T, rng=rng)
        diagnostics = {f"ransac.{k}": v for k, v in coarse.diagnostics.items()}
        diagnostics.update({f"icp.{k}": v for k, v in fine.diagnostics.items()})
        return Result(
            T=fine.T,
            converged=coarse.converged and fine.converged,
            diagnostics=diagnostics,
            stage_times={**coarse.stage_times, "icp": time.perf_counter() - t0},
        )
