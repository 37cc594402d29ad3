"""Coloured ICP (Park, Zhou & Koltun, ICCV 2017), ``icp-color``, Open3D backend.

See docs/algorithms.md §1.4. Wraps ``open3d.pipelines.registration.registration_colored_icp`` in the
multi-scale schedule of Open3D's coloured-ICP tutorial: at each level both clouds are voxel-downsampled
with radius r, normals are estimated (hybrid radius ``normal_factor``·r, at most ``normal_max_nn``
neighbours), and coloured ICP runs with correspondence distance r, starting where the previous level
stopped. Open3D's ``transformation`` maps source → target, our convention, so nothing is converted.

A cloud without colours is an error (not a silent fallback to point-to-plane ICP): a run that asked for
coloured ICP must not report geometric-only results under its name. ``icp-plane`` is the geometric method.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import as_rigid_transform
from regbench.methods._open3d import colored_icp, to_o3d
from regbench.registrar import (
    Registrar,
    RegistrarInfo,
    require_non_negative,
    require_positive,
    require_registrable,
)
from regbench.types import PointCloud, Result


def _sequence(value: Any, name: str, *, integer: bool) -> list[float]:
    """A non-empty list/tuple of positive finite numbers (integers with ``integer``), else ConfigError."""
    what = "positive integers" if integer else "positive numbers"
    if not isinstance(value, list | tuple) or not value:
        raise ConfigError(f"parameter {name}: expected a non-empty list of {what}, got {value!r}")
    for item in value:
        kind = int if integer else (int, float)
        if isinstance(item, bool) or not isinstance(item, kind) or not (item > 0 and math.isfinite(item)):
            raise ConfigError(f"parameter {name}: expected a list of {what}, got {value!r}")
    return [float(v) for v in value]


class ColoredICP(Registrar):
    """Multi-scale coloured ICP: a joint geometric (point-to-plane) and photometric objective.

    Args:
        voxel_size: the finest level's radius r, metres (the tutorial's 0.01 m). Level k uses
            ``level_factors[k] · voxel_size`` as its voxel, its correspondence distance and (× normal_factor)
            its normal radius.
        level_factors: coarse → fine multiples of ``voxel_size`` (default 4, 2, 1: 0.04 / 0.02 / 0.01 m).
        max_iterations: iteration cap per level, as many entries as levels (default 50, 30, 14).
        normal_factor: normal-estimation radius as a multiple of the level's radius (default 2).
        normal_max_nn: at most this many neighbours per normal (default 30, at least 3).
        lambda_geometric: weight of the geometric term in [0, 1]; 1 − λ weighs colour (Open3D's 0.968).
        relative_fitness, relative_rmse: Open3D's per-level stopping tolerances (absolute changes of fitness
            and of inlier RMSE, the latter in metres).
    """

    name: ClassVar[str] = "icp-color"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(
        kind="local", needs_init=True, needs_normals=True, uses_colors=True
    )
    # Only these are lengths: the levels are multiples of voxel_size, so scaling it scales them all.
    length_params: ClassVar[tuple[str, ...]] = ("voxel_size", "relative_rmse")

    def __init__(
        self,
        *,
        voxel_size: float = 0.01,
        level_factors: Sequence[float] = (4.0, 2.0, 1.0),
        max_iterations: Sequence[int] = (50, 30, 14),
        normal_factor: float = 2.0,
        normal_max_nn: int = 30,
        lambda_geometric: float = 0.968,
        relative_fitness: float = 1e-6,
        relative_rmse: float = 1e-6,
    ) -> None:
        self.voxel_size = voxel_size
        self.level_factors = level_factors
        self.max_iterations = max_iterations
        self.normal_factor = normal_factor
        self.normal_max_nn = normal_max_nn
        self.lambda_geometric = lambda_geometric
        self.relative_fitness = relative_fitness
        self.relative_rmse = relative_rmse

    def check_params(self) -> None:
        """ConfigError for a bad length, schedule or normal setting, λ ∉ [0, 1], a negative tolerance."""
        require_positive(self.voxel_size, "voxel_size")
        if not math.isfinite(self.voxel_size):
            raise ConfigError(f"parameter voxel_size: expected a finite length, got {self.voxel_size!r}")
        factors = _sequence(self.level_factors, "level_factors", integer=False)
        iterations = _sequence(self.max_iterations, "max_iterations", integer=True)
        if len(factors) != len(iterations):
            raise ConfigError(
                f"parameters level_factors and max_iterations: one iteration cap per level, got "
                f"{len(factors)} levels and {len(iterations)} caps"
            )
        require_positive(self.normal_factor, "normal_factor")
        require_positive(self.normal_max_nn, "normal_max_nn", integer=True)
        if self.normal_max_nn < 3:  # a plane fit needs three points
            raise ConfigError(f"parameter normal_max_nn: expected an integer ≥ 3, got {self.normal_max_nn!r}")
        lam = self.lambda_geometric
        if isinstance(lam, bool) or not isinstance(lam, int | float) or not 0.0 <= lam <= 1.0:
            raise ConfigError(f"parameter lambda_geometric: expected a number in [0, 1], got {lam!r}")
        require_non_negative(self.relative_fitness, "relative_fitness")
        require_non_negative(self.relative_rmse, "relative_rmse")

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Refine ``init`` (4×4, target ← source) coarse to fine; ``rng`` is unused (deterministic).

        Both clouds need (N,3) colours in [0, 1]; given normals are ignored (each level estimates its own on
        the downsampled cloud, as the tutorial does). Diagnostics are the last completed level's Open3D
        ``fitness``, ``inlier_rmse`` (metres) and ``n_correspondences``, and ``levels_run``. A level that
        loses every correspondence stops the schedule: T is the previous level's, ``converged`` is False.
        """
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        for role, cloud in (("source", source), ("target", target)):
            if cloud.colors is None:
                raise InvalidInputError(
                    f"{role}: icp-color needs coloured clouds and this one has no colours",
                    hint="use icp-plane for clouds without colour",
                )
        T = as_rigid_transform(init, "init")
        src = to_o3d(source, with_normals=False, with_colors=True)
        tgt = to_o3d(target, with_normals=False, with_colors=True)
        out = colored_icp(
            src,
            tgt,
            T,
            [float(f) * float(self.voxel_size) for f in self.level_factors],
            [int(i) for i in self.max_iterations],
            normal_factor=float(self.normal_factor),
            normal_max_nn=int(self.normal_max_nn),
            lambda_geometric=float(self.lambda_geometric),
            relative_fitness=float(self.relative_fitness),
            relative_rmse=float(self.relative_rmse),
        )
        # As with icp, Open3D reports neither the stopping reason nor the iteration count; ``converged`` is
        # False only when a level diverged and the estimate is the previous level's.
        return Result(
            T=out.T,
            converged=out.converged,
            iterations=None,
            diagnostics={
                "fitness": out.fitness,
                "inlier_rmse": out.inlier_rmse,
                "n_correspondences": out.n_correspondences,
                "levels_run": out.levels_run,
            },
        )
