"""KISS-ICP's registration core used pairwise (``kiss-icp``), from the optional ``kiss-icp`` library.

See docs/algorithms.md §1.6. KISS-ICP (Vizzo et al. 2023) is a LiDAR odometry pipeline: per scan it
deskews with a constant-velocity model, predicts the pose from the last motion, adapts its correspondence
threshold σ from the history of prediction errors, and registers the scan to a local voxel map it keeps
updating. Of these only the registration is a pairwise operation, and it is public Python API
(``kiss_icp.registration.Registration``, ``kiss_icp.mapping.VoxelHashMap``,
``kiss_icp.voxelization.voxel_down_sample``): this registrar builds the map from the target alone and
registers the source to it, exactly as KISS-ICP registers a scan to its map, with σ fixed (KISS-ICP's own
``fixed_threshold`` mode). Deskewing, the motion prediction and the adaptive σ need a sequence of scans
and are not used, so this benchmarks KISS-ICP's point-to-point ICP with its Geman–McClure kernel, not
its odometry. The map keeps at most ``max_points_per_voxel`` target points per voxel of ``voxel_size``
(from the target downsampled at ``voxel_size``/2), and the source is downsampled at ``voxel_size``/2 then
1.5·``voxel_size``, as KISS-ICP does with each scan. Its result maps source into map = target
coordinates: our convention.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from regbench.errors import InvalidInputError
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

_registration, MISSING = optional_import("kiss_icp.registration", "kiss-icp")
_mapping, _ = optional_import("kiss_icp.mapping", "kiss-icp")
_voxelization, _ = optional_import("kiss_icp.voxelization", "kiss-icp")


def _finite_positive(value: Any, name: str) -> None:
    require_positive(value, name)
    require_finite(value, name)


class KissICP(Registrar):
    """KISS-ICP's scan-to-map registration, the target as the map (see the module docstring).

    Args:
        voxel_size: the map's voxel (metres). KISS-ICP's default is max_range/100 (1 m for its 100 m
            LiDAR default); 0.02 m suits the object- and room-scale pairs of regbench's suites.
        max_points_per_voxel: target points the map keeps per voxel (KISS-ICP's default 20).
        threshold: KISS-ICP's σ, fixed (metres): correspondences within 3σ, Geman–McClure kernel of
            width σ. KISS-ICP starts its adaptive σ at 2 m for LiDAR; 0.1 m here, for the same reason.
        max_num_iterations, convergence_criterion: KISS-ICP's defaults (500; stop when the update's norm
            falls below 1e-4).
        num_threads: threads of the registration; ``None``: the run's ``--threads``.
    """

    name: ClassVar[str] = "kiss-icp"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_init=True)
    length_params: ClassVar[tuple[str, ...]] = ("voxel_size", "threshold")

    def __init__(
        self,
        *,
        voxel_size: float = 0.02,
        max_points_per_voxel: int = 20,
        threshold: float = 0.1,
        max_num_iterations: int = 500,
        convergence_criterion: float = 1e-4,
        num_threads: int | None = None,
    ) -> None:
        self.voxel_size = voxel_size
        self.max_points_per_voxel = max_points_per_voxel
        self.threshold = threshold
        self.max_num_iterations = max_num_iterations
        self.convergence_criterion = convergence_criterion
        self.num_threads = num_threads

    @classmethod
    def unavailable(cls) -> str | None:
        return MISSING

    def check_params(self) -> None:
        """Raise ConfigError for a non-positive voxel, σ, tolerance or count."""
        _finite_positive(self.voxel_size, "voxel_size")
        require_positive(self.max_points_per_voxel, "max_points_per_voxel", integer=True)
        _finite_positive(self.threshold, "threshold")
        require_positive(self.max_num_iterations, "max_num_iterations", integer=True)
        _finite_positive(self.convergence_criterion, "convergence_criterion")
        require_positive(self.num_threads, "num_threads", allow_none=True, integer=True)

    def setup(self, device: str = "cpu") -> None:
        require_library(self.name, MISSING)

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Register the downsampled source to the target's voxel map from ``init`` (4×4, target ← source).

        ``rng`` is unused. KISS-ICP returns only the pose (no convergence flag, iteration count or
        residual), so the diagnostics are the point counts it used and the thread count.
        """
        require_library(self.name, MISSING)
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        T0 = as_rigid_transform(init, "init")
        v = float(self.voxel_size)
        down = _voxelization.voxel_down_sample
        # KISS-ICP's bindings refuse read-only arrays (PointCloud's are): hand them private copies.
        target_down = down(np.array(target.points, dtype=np.float64, copy=True), 0.5 * v)
        source_down = down(down(np.array(source.points, dtype=np.float64, copy=True), 0.5 * v), 1.5 * v)
        if len(source_down) < 3:
            raise InvalidInputError(
                f"source: only {len(source_down)} points remain after downsampling at {1.5 * v} m",
                hint="use a smaller voxel_size",
            )
        # max_distance only prunes the map around a moving sensor, which a pair has not: never prune.
        voxel_map = _mapping.VoxelHashMap(
            voxel_size=v, max_distance=math.inf, max_points_per_voxel=int(self.max_points_per_voxel)
        )
        voxel_map.add_points(target_down)
        threads = run_threads(self.num_threads)
        registration = _registration.Registration(
            max_num_iterations=int(self.max_num_iterations),
            convergence_criterion=float(self.convergence_criterion),
            max_num_threads=threads,
        )
        sigma = float(self.threshold)
        T = registration.align_points_to_map(
            points=source_down,
            voxel_map=voxel_map,
            initial_guess=T0,
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        return Result(
            T=np.array(T, dtype=np.float64, copy=True).reshape(4, 4),
            converged=True,
            iterations=None,
            diagnostics={
                "n_source_used": len(source_down),
                "n_map_points": len(voxel_map.point_cloud()),
                "num_threads_used": threads,
            },
        )
