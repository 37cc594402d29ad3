"""Generalized ICP (``gicp``) and voxelized GICP (``vgicp``) from the optional ``small_gicp`` library.

See docs/algorithms.md §1.5. GICP (Segal, Hähnel & Thrun 2009) models every point as a Gaussian whose
covariance comes from its k nearest neighbours and minimises the distribution-to-distribution
(Mahalanobis) distance between matched points; VGICP (Koide et al. 2021) matches each source Gaussian
to the Gaussian of the target voxel it falls in, so no nearest-neighbour search runs per iteration. Both
are small_gicp's C++ code (``pip install small_gicp`` or ``regbench[peers]``); without it both
registrars show as unavailable in ``regbench list``. small_gicp's ``T_target_source`` maps source into
target coordinates: our convention, so nothing is converted.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import as_rigid_transform
from regbench.methods._optional import optional_import, require_library, run_threads
from regbench.registrar import (
    Registrar,
    RegistrarInfo,
    require_finite,
    require_positive,
    require_registrable,
)
from regbench.types import PointCloud, Result

small_gicp, MISSING = optional_import("small_gicp", "small_gicp")


def _require_finite_positive(value: Any, name: str, *, allow_none: bool = False) -> None:
    require_positive(value, name, allow_none=allow_none)
    require_finite(value, name)


class _SmallGICP(Registrar):
    """Shared parameters, preprocessing and the small_gicp call; subclasses pick GICP or VGICP."""

    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_init=True)
    length_params: ClassVar[tuple[str, ...]] = (
        "max_correspondence_distance",
        "translation_epsilon",
        "voxel_size",
    )

    max_correspondence_distance: float
    max_iterations: int
    rotation_epsilon_deg: float
    translation_epsilon: float
    num_neighbors: int
    voxel_size: float | None
    num_threads: int | None

    @classmethod
    def unavailable(cls) -> str | None:
        return MISSING

    def check_params(self) -> None:
        """Raise ConfigError for non-positive distances, tolerances or counts, or fewer than 5 neighbours."""
        _require_finite_positive(self.max_correspondence_distance, "max_correspondence_distance")
        require_positive(self.max_iterations, "max_iterations", integer=True)
        _require_finite_positive(self.rotation_epsilon_deg, "rotation_epsilon_deg")
        _require_finite_positive(self.translation_epsilon, "translation_epsilon")
        require_positive(self.num_neighbors, "num_neighbors", integer=True)
        if self.num_neighbors < 5:  # small_gicp sets an identity covariance below 5 neighbours
            raise ConfigError(f"parameter num_neighbors: expected an integer ≥ 5, got {self.num_neighbors!r}")
        _require_finite_positive(self.voxel_size, "voxel_size", allow_none=True)
        require_positive(self.num_threads, "num_threads", allow_none=True, integer=True)

    def setup(self, device: str = "cpu") -> None:
        require_library(self.name, MISSING)

    def _cloud(self, cloud: PointCloud, role: str, threads: int) -> Any:
        """small_gicp's copy of ``cloud`` (voxel-downsampled when ``voxel_size`` is set), with covariances.

        The voxel grid runs on one thread: small_gicp documents its multi-threaded grid as varying from
        run to run (up to 10% more points), which would break determinism; covariances use ``threads``.
        """
        points = np.array(cloud.points, dtype=np.float64, order="C", copy=True)
        pc = small_gicp.PointCloud(points)
        if self.voxel_size is not None:
            pc = small_gicp.voxelgrid_sampling(pc, float(self.voxel_size), num_threads=1)
            if len(pc) < 3:
                raise InvalidInputError(
                    f"{role}: only {len(pc)} points remain after voxel downsampling at {self.voxel_size} m",
                    hint="use a smaller voxel_size",
                )
        tree = small_gicp.KdTree(pc, num_threads=threads)
        small_gicp.estimate_covariances(pc, tree, num_neighbors=int(self.num_neighbors), num_threads=threads)
        return pc, tree

    def _align(self, source: Any, target: Any, target_tree: Any, T0: np.ndarray, threads: int) -> Any:
        raise NotImplementedError

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Refine ``init`` (4×4, target ← source); ``rng`` is unused (the method is deterministic).

        Diagnostics: small_gicp's final ``error`` (the summed Mahalanobis cost), ``num_inliers`` (matched
        source points), the point counts after downsampling and the thread count used.
        """
        require_library(self.name, MISSING)
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        T0 = as_rigid_transform(init, "init")
        threads = run_threads(self.num_threads)
        src, _ = self._cloud(source, "source", threads)
        tgt, tgt_tree = self._cloud(target, "target", threads)
        result = self._align(src, tgt, tgt_tree, T0, threads)
        return Result(
            T=np.array(result.T_target_source, dtype=np.float64, copy=True).reshape(4, 4),
            converged=bool(result.converged),
            iterations=int(result.iterations),
            diagnostics={
                "error": float(result.error),
                "num_inliers": int(result.num_inliers),
                "n_source_used": len(src),
                "n_target_used": len(tgt),
                "num_threads_used": threads,
            },
        )

    def _criteria(self) -> dict[str, Any]:
        return {
            "max_correspondence_distance": float(self.max_correspondence_distance),
            "max_iterations": int(self.max_iterations),
            "rotation_epsilon": math.radians(float(self.rotation_epsilon_deg)),
            "translation_epsilon": float(self.translation_epsilon),
        }


class SmallGICP(_SmallGICP):
    """Generalized ICP (small_gicp ``registration_type="GICP"``) on the full clouds or a voxel grid.

    Args:
        max_correspondence_distance: matches farther apart than this (metres) are dropped; small_gicp's
            default, 1.0 m.
        max_iterations: Gauss–Newton iteration cap (small_gicp's default 20).
        rotation_epsilon_deg, translation_epsilon: stop when an update rotates less than this (degrees)
            and moves less than this (metres); small_gicp's defaults 0.1° and 1e-3 m.
        num_neighbors: neighbours of each point's covariance (small_gicp's default for covariances, 20).
        voxel_size: voxel-grid downsample both clouds at this size first (metres); ``None``: all points.
        num_threads: threads for covariances, the k-d tree and the optimisation; ``None``: the run's
            ``--threads``.
    """

    name: ClassVar[str] = "gicp"

    def __init__(
        self,
        *,
        max_correspondence_distance: float = 1.0,
        max_iterations: int = 20,
        rotation_epsilon_deg: float = 0.1,
        translation_epsilon: float = 1e-3,
        num_neighbors: int = 20,
        voxel_size: float | None = None,
        num_threads: int | None = None,
    ) -> None:
        self.max_correspondence_distance = max_correspondence_distance
        self.max_iterations = max_iterations
        self.rotation_epsilon_deg = rotation_epsilon_deg
        self.translation_epsilon = translation_epsilon
        self.num_neighbors = num_neighbors
        self.voxel_size = voxel_size
        self.num_threads = num_threads

    def _align(self, source: Any, target: Any, target_tree: Any, T0: np.ndarray, threads: int) -> Any:
        return small_gicp.align(
            target,
            source,
            target_tree,
            init_T_target_source=T0,
            registration_type="GICP",
            num_threads=threads,
            **self._criteria(),
        )


#: Why ``vgicp`` misses the suite's local tolerance (0.5°): measured over 3 suite seeds × 5 trials at voxel
#: 0.1, 0.15, 0.2 and 0.3 m (20 or 50 iterations alike), typical errors 0.3–1° and 3–5° in about one
#: trial in five; no resolution passed. One Gaussian per voxel blurs the fixture's edges and thin parts.
VGICP_COARSE = "voxel Gaussians blur the 1 m fixture: 0.3-1 deg typical, 3-5 deg in ~1 of 5 (measured)"


class SmallVGICP(_SmallGICP):
    """Voxelized GICP (small_gicp ``GaussianVoxelMap``): the target becomes one Gaussian per voxel of
    ``voxel_resolution`` metres, and each source point is matched to the voxel it falls in.

    A source point only finds a target voxel within about one voxel of it, so ``voxel_resolution`` bounds
    the capture range as well as the accuracy: small_gicp's default (1 m) suits LiDAR scenes; 0.1 m here
    suits the object- and room-scale pairs regbench's suites hold (measured in docs/algorithms.md §1.5).
    The other parameters are those of :class:`SmallGICP`.
    """

    name: ClassVar[str] = "vgicp"
    length_params: ClassVar[tuple[str, ...]] = (*_SmallGICP.length_params, "voxel_resolution")

    def __init__(
        self,
        *,
        voxel_resolution: float = 0.1,
        max_correspondence_distance: float = 1.0,
        max_iterations: int = 20,
        rotation_epsilon_deg: float = 0.1,
        translation_epsilon: float = 1e-3,
        num_neighbors: int = 20,
        voxel_size: float | None = None,
        num_threads: int | None = None,
    ) -> None:
        self.voxel_resolution = voxel_resolution
        self.max_correspondence_distance = max_correspondence_distance
        self.max_iterations = max_iterations
        self.rotation_epsilon_deg = rotation_epsilon_deg
        self.translation_epsilon = translation_epsilon
        self.num_neighbors = num_neighbors
        self.voxel_size = voxel_size
        self.num_threads = num_threads

    def expected_failed_checks(self) -> dict[str, str]:
        return {"known_transform": VGICP_COARSE}

    def check_params(self) -> None:
        """As for GICP, plus a positive, finite ``voxel_resolution``."""
        super().check_params()
        _require_finite_positive(self.voxel_resolution, "voxel_resolution")

    def _align(self, source: Any, target: Any, target_tree: Any, T0: np.ndarray, threads: int) -> Any:
        voxels = small_gicp.GaussianVoxelMap(float(self.voxel_resolution))
        voxels.insert(target)
        return small_gicp.align(
            voxels, source, init_T_target_source=T0, num_threads=threads, **self._criteria()
        )
