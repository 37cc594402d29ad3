"""Shared parts of the FPFH-based global registrars (``fgr``, ``frr``, ``frr-icp``).

Each takes the full clouds and downsamples inside, so a refinement can still use the full clouds.
Distances are given as multiples of the voxel size ``voxel_size`` (metres), as in Open3D's recipe.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from regbench.errors import ConfigError
from regbench.methods._features import FeatureRecipe
from regbench.registrar import Registrar, require_positive, require_registrable
from regbench.types import PointCloud

#: The parameters every FPFH-based registrar takes, with their defaults (Open3D tutorial, ToF seed).
FEATURE_DEFAULTS: dict[str, Any] = {
    "voxel_size": 0.05,
    "normal_factor": 2.0,
    "normal_max_nn": 30,
    "feature_factor": 5.0,
    "feature_max_nn": 100,
}


class FeatureRegistrar(Registrar):
    """A registrar that matches FPFH features of voxel-downsampled clouds."""

    length_params: ClassVar[tuple[str, ...]] = ("voxel_size",)  # every other distance is a multiple of it

    voxel_size: float
    normal_factor: float
    normal_max_nn: int
    feature_factor: float
    feature_max_nn: int
    seed: int | None

    def recipe(self) -> FeatureRecipe:
        return FeatureRecipe(
            voxel=float(self.voxel_size),
            normal_factor=float(self.normal_factor),
            normal_max_nn=int(self.normal_max_nn),
            feature_factor=float(self.feature_factor),
            feature_max_nn=int(self.feature_max_nn),
        )

    def check_params(self) -> None:
        require_positive(self.voxel_size, "voxel_size")
        if not math.isfinite(self.voxel_size):
            raise ConfigError(f"parameter voxel_size: expected a finite length, got {self.voxel_size!r}")
        for name in ("normal_factor", "feature_factor"):
            require_positive(getattr(self, name), name)
        for name in ("normal_max_nn", "feature_max_nn"):
            require_positive(getattr(self, name), name, integer=True)
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)):
            raise ConfigError(f"parameter seed: expected an integer or None, got {self.seed!r}")

    def _check_inputs(self, source: PointCloud, target: PointCloud) -> None:
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")

    def _seed(self, rng: np.random.Generator) -> int:
        """The seed of Open3D's random engine: the ``seed`` param, else a draw from the job's rng."""
        return int(self.seed) if self.seed is not None else int(rng.integers(0, 2**31 - 1))
