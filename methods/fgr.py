"""FGR: FPFH features + Fast Global Registration (Zhou, Park & Koltun 2016), Open3D's C++ implementation.

Settings as in docs/algorithms.md §5.3 and the Open3D tutorial; the correspondence distance is
``max_correspondence_factor·v`` (0.5v), division factor 1.4, 64 iterations, tuple test 0.95 with ≤ 1000
tuples; each is a recorded parameter.

One deliberate difference from Open3D's Python defaults: ``decrease_mu`` is on by default, i.e. the
graduated non-convexity of the paper (μ ← μ/1.4 every 4 iterations down to the correspondence distance).
Open3D's option defaults it to off, which keeps μ at its large start value, so the Geman–McClure kernel
never becomes robust: on the 3DMatch demo pair that gives 9–98° errors against 1.7–3° with annealing.
The ``@tutorial`` and ``@tof-seed`` presets reproduce the scripts that used Open3D's defaults
(``decrease_mu`` off).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np
import open3d as o3d

from regbench.errors import ConfigError
from regbench.methods._features import compute_features, seed_open3d
from regbench.methods._global import FEATURE_DEFAULTS, FeatureRegistrar
from regbench.methods._open3d import as_transform
from regbench.metrics import hit_rate_and_inlier_rmse
from regbench.registrar import Preset, RegistrarInfo, require_positive
from regbench.types import PointCloud, Result

_reg = o3d.pipelines.registration


class FastGlobalRegistration(FeatureRegistrar):
    """FPFH + FGR (Open3D ``registration_fgr_based_on_feature_matching``), from any initial pose.

    Args:
        voxel_size, normal_factor, normal_max_nn, feature_factor, feature_max_nn: as for ``frr``.
        max_correspondence_factor: FGR's ``maximum_correspondence_distance`` = factor·v (0.5v).
        iteration_number, division_factor, decrease_mu, use_absolute_scale, tuple_scale,
        maximum_tuple_count, tuple_test: Open3D's ``FastGlobalRegistrationOption`` fields.
        seed: Open3D random seed (the tuple test samples); ``None`` draws one from the job's rng.
    """

    name: ClassVar[str] = "fgr"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="global", needs_init=False)
    presets: ClassVar[dict[str, Preset]] = {
        "tutorial": Preset(
            {"decrease_mu": False}, doc="Open3D's tutorial: Open3D's option defaults (no μ annealing)"
        ),
        "tof-seed": Preset({"decrease_mu": False}, doc="the ToF seed code: the Open3D tutorial's FGR call"),
    }

    def __init__(
        self,
        *,
        voxel_size: float = FEATURE_DEFAULTS["voxel_size"],
        normal_factor: float = FEATURE_DEFAULTS["normal_factor"],
        normal_max_nn: int = FEATURE_DEFAULTS["normal_max_nn"],
        feature_factor: float = FEATURE_DEFAULTS["feature_factor"],
        feature_max_nn: int = FEATURE_DEFAULTS["feature_max_nn"],
        max_correspondence_factor: float = 0.5,
        iteration_number: int = 64,
        division_factor: float = 1.4,
        decrease_mu: bool = True,
        use_absolute_scale: bool = False,
        tuple_scale: float = 0.95,
        maximum_tuple_count: int = 1000,
        tuple_test: bool = True,
        seed: int | None = None,
    ) -> None:
        self.voxel_size = voxel_size
        self.normal_factor = normal_factor
        self.normal_max_nn = normal_max_nn
        self.feature_factor = feature_factor
        self.feature_max_nn = feature_max_nn
        self.max_correspondence_factor = max_correspondence_factor
        self.iteration_number = iteration_number
        self.division_factor = division_factor
        self.decrease_mu = decrease_mu
        self.use_absolute_scale = use_absolute_scale
        self.tuple_scale = tuple_scale
        self.maximum_tuple_count = maximum_tuple_count
        self.tuple_test = tuple_test
        self.seed = seed

    def check_params(self) -> None:
        super().check_params()
        require_positive(self.max_correspondence_factor, "max_correspondence_factor")
        require_positive(self.iteration_number, "iteration_number", integer=True)
        require_positive(self.maximum_tuple_count, "maximum_tuple_count", integer=True)
        if not self.division_factor > 1.0:
            raise ConfigError(
                f"parameter division_factor: expected a number > 1, got {self.division_factor!r}"
            )
        if not 0.0 < self.tuple_scale < 1.0:
            raise ConfigError(f"parameter tuple_scale: expected a ratio in (0, 1), got {self.tuple_scale!r}")

    def option(self) -> _reg.FastGlobalRegistrationOption:
        return _reg.FastGlobalRegistrationOption(
            division_factor=float(self.division_factor),
            use_absolute_scale=bool(self.use_absolute_scale),
            decrease_mu=bool(self.decrease_mu),
            maximum_correspondence_distance=float(self.max_correspondence_factor * self.voxel_size),
            iteration_number=int(self.iteration_number),
            tuple_scale=float(self.tuple_scale),
            maximum_tuple_count=int(self.maximum_tuple_count),
            tuple_test=bool(self.tuple_test),
        )

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Global estimate (4×4, target ← source); ``init`` is not used (the method needs none)."""
        self._check_inputs(source, target)
        recipe = self.recipe()
        t0 = time.perf_counter()
        src, tgt = compute_features(source, recipe, "source"), compute_features(target, recipe, "target")
        t1 = time.perf_counter()
        seed = self._seed(rng)
        seed_open3d(seed)
        result = _reg.registration_fgr_based_on_feature_matching(
            src.cloud, tgt.cloud, src.fpfh, tgt.fpfh, self.option()
        )
        t2 = time.perf_counter()
        T = as_transform(result.transformation)
        # Open3D's FGR result carries no fitness; score it on the downsampled clouds at the FGR distance.
        fitness, rmse = hit_rate_and_inlier_rmse(
            np.asarray(src.cloud.points),
            np.asarray(tgt.cloud.points),
            T,
            self.max_correspondence_factor * self.voxel_size,
        )
        return Result(
            T=T,
            converged=True,
            diagnostics={
                "seed": seed,
                "fitness": fitness,
                "inlier_rmse": rmse,
                "n_source_down": len(src),
                "n_target_down": len(tgt),
            },
            stage_times={"features": t1 - t0, "fgr": t2 - t1},
        )
