"""Rigid Coherent Point Drift (``cpd``): our own torch implementation, CPU or CUDA (docs/algorithms.md §2).

The source is the moving set Y (the centroids of a Gaussian mixture with one isotropic σ²), the target
the fixed set X; a uniform component of weight ``w`` absorbs outliers. EM alternates an E-step
(posteriors P, :mod:`.estep`) and a closed-form M-step (weighted Procrustes with reflection guard,
optional scale, σ², :mod:`.mstep`); :mod:`.solver` holds the loop and the two schedules:

* ``mode="exact"``: dense E-steps over blocks of target columns (memory M·block_size), every iteration.
* ``mode="fast"`` (default): coarse-to-fine. Dense E-steps on fixed-seed random subsamples of at most
  ``coarse_points`` points while σ is large, until that coarse problem converges to ``coarse_tol``;
  then the full sets with a KD-tree truncated E-step (all pairs within ρ = σ·sqrt(2 ln(1/ε)), each
  dropped term below ε of the largest), which falls back to the dense E-step while ρ is still too
  large for truncation to pay. The final iterations therefore solve the full-resolution problem, so
  ``fast`` lands on the exact mode's fixed point up to the truncation ε and the stopping tolerance.
  With at most ``coarse_points`` points in each set, ``fast`` *is* ``exact``.

Both clouds are mapped into the target's unit cube with one shared :class:`~regbench.geometry.Normalizer`
(centre of the target's bounding box, its largest extent), so distances are O(1) and the uniform
outlier density 1/N per target point means "uniform over the target's bounding cube", whatever the
units. The estimate is de-normalised back to metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from regbench.errors import ConfigError
from regbench.geometry import Normalizer, as_rigid_transform, make_transform, transform_points
from regbench.methods._torch import TorchDevice, device_type, require_available
from regbench.methods.cpd.mstep import Similarity
from regbench.methods.cpd.solver import EMSettings, Stage, exact_schedule, fast_schedule
from regbench.registrar import Registrar, RegistrarInfo, require_positive, require_registrable
from regbench.types import PointCloud, Result

__all__ = ["CPDRun", "RigidCPD"]

MODES = ("exact", "fast")
DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class CPDRun:
    """Everything one registration produced: the result and the EM stages behind it.

    Attributes:
        result: what :meth:`RigidCPD.register` returns.
        stages: the EM runs in order (``exact``; or ``coarse`` then ``fine``), each with its per-iteration
            NLL and σ² history (normalised units).
        normalizer: the shared normaliser the EM ran under.
        scale: the estimated scale s (1.0 with ``with_scale=False``).
    """

    result: Result
    stages: list[Stage]
    normalizer: Normalizer
    scale: float


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _require(ok: bool, name: str, expected: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"parameter {name}: expected {expected}, got {value!r}")


def denormalize_similarity(T: Similarity, norm: Normalizer) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) in metres of a similarity estimated in normalised units.

    With x' = (x − c)/a on both sides, x' = sRy' + t' becomes x = sRy + (a·t' + c − sRc).
    """
    t = norm.scale * T.t + norm.center - T.s * (T.R @ norm.center)
    return T.R, t, T.s


class RigidCPD(TorchDevice, Registrar):
    """Rigid (optionally similarity) Coherent Point Drift, Myronenko & Song (TPAMI 2010).

    Args:
        w: weight of the uniform outlier component, in [0, 1).
        max_iter: EM iterations at most (over all stages of ``fast``).
        tol: stop when the negative log-likelihood changes by less than ``tol`` relative to its value;
            0 disables the early stop, so exactly ``max_iter`` iterations run (unless σ² collapses).
        with_scale: also estimate a scale s (x_t ≈ s·R·x_s + t); ``Result.T`` keeps (R, t) and
            ``diagnostics["scale"]`` holds s.
        mode: ``"exact"`` (dense E-steps throughout) or ``"fast"`` (coarse-to-fine with KD-tree
            truncation; see the module docstring).
        dtype: ``"float32"`` or ``"float64"``, the precision of the dense E-step (the M-step, the
            truncated E-step's pair arithmetic and every accumulation are float64).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:1"``…; ``None`` uses the device given to :meth:`setup`
            (cpu by default).
        block_size: target columns per dense E-step block (memory: M·block_size values).
        coarse_points: ``fast`` only: size of the coarse subsample of each larger set.
        coarse_tol: ``fast`` only: the coarse stage hands over once its relative NLL change is below
            max(tol, coarse_tol) (or after max_iter // 2 iterations).
        truncation_eps: ``fast`` only: ε of the truncated E-step, in (0, 1); ρ = σ·sqrt(2 ln(1/ε)).

    Diagnostics: ``scale``, ``sigma2`` (final σ², m²), ``nll`` (the last E-step's NLL, normalised
    units), ``iterations``, ``stop`` (tol | sigma2 | max_iter | no_support), ``mode``,
    ``iterations_coarse``, ``iterations_fine``, ``dense_steps``, ``normalizer_scale`` (m).
    """

    name: ClassVar[str] = "cpd"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(
        kind="local", needs_init=True, deterministic=True, devices=("cpu", "cuda")
    )

    def __init__(
        self,
        *,
        w: float = 0.1,
        max_iter: int = 150,
        tol: float = 1e-5,
        with_scale: bool = False,
        mode: str = "fast",
        dtype: str = "float32",
        device: str | None = None,
        block_size: int = 4096,
        coarse_points: int = 2000,
        coarse_tol: float = 1e-4,
        truncation_eps: float = 1e-4,
    ) -> None:
        self.w = w
        self.max_iter = max_iter
        self.tol = tol
        self.with_scale = with_scale
        self.mode = mode
        self.dtype = dtype
        self.device = device
        self.block_size = block_size
        self.coarse_points = coarse_points
        self.coarse_tol = coarse_tol
        self.truncation_eps = truncation_eps

    def check_params(self) -> None:
        """Raise ConfigError for any out-of-range or mistyped parameter."""
        _require(_finite_number(self.w) and 0 <= self.w < 1, "w", "a number in [0, 1)", self.w)
        require_positive(self.max_iter, "max_iter", integer=True)
        _require(_finite_number(self.tol) and self.tol >= 0, "tol", "a finite number ≥ 0", self.tol)
        _require(isinstance(self.with_scale, bool), "with_scale", "True or False", self.with_scale)
        _require(self.mode in MODES, "mode", f"one of {MODES}", self.mode)
        _require(self.dtype in DTYPES, "dtype", f"one of {tuple(DTYPES)}", self.dtype)
        if self.device is not None:
            device_type(self.device)
        require_positive(self.block_size, "block_size", integer=True)
        require_positive(self.coarse_points, "coarse_points", integer=True)
        _require(self.coarse_points >= 10, "coarse_points", "an integer ≥ 10", self.coarse_points)
        ok = _finite_number(self.coarse_tol) and self.coarse_tol >= 0
        _require(ok, "coarse_tol", "a finite number ≥ 0", self.coarse_tol)
        ok = _finite_number(self.truncation_eps) and 0 < self.truncation_eps < 1
        _require(ok, "truncation_eps", "a number in (0, 1)", self.truncation_eps)

    def setup(self, device: str = "cpu") -> None:
        """Remember ``device`` for runs with ``device=None``; fail early if it is not available."""
        self._use_setup_device(device)

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Estimate the 4×4 float64 transform target ← source from ``init``; ``rng`` is unused.

        The source is posed by ``init`` first, CPD registers that onto the target, and the estimate is
        composed with ``init``. Deterministic: the fast mode's subsample has a fixed seed.
        """
        return self.solve(source, target, init=init).result

    @torch.no_grad()
    def solve(self, source: PointCloud, target: PointCloud, *, init: np.ndarray) -> CPDRun:
        """:meth:`register`, also returning the EM stages (per-iteration NLL and σ²) and the normaliser."""
        self.check_params()
        require_registrable(source, "source")
        require_registrable(target, "target")
        T0 = as_rigid_transform(init, "init")
        device = self._device()
        require_available(device)
        norm = Normalizer.unit_cube(target.points)
        X64 = torch.from_numpy(norm.points(target.points)).to(device)
        Y64 = torch.from_numpy(norm.points(transform_points(T0, source.points))).to(device)
        stages = self._schedule(X64, Y64)
        final = stages[-1].trace
        R, t, s = denormalize_similarity(final.T, norm)
        T = make_transform(R @ T0[:3, :3], s * (R @ T0[:3, 3]) + t)
        counts = {stage.name: stage.trace.iterations for stage in stages}
        iterations = sum(counts.values())
        diagnostics = {
            "scale": float(s),
            "sigma2": float(final.sigma2 * norm.scale**2),
            "nll": float(final.nll[-1]) if final.nll else float("nan"),
            "iterations": iterations,
            "stop": final.stop,
            "mode": self.mode,
            "iterations_coarse": counts.get("coarse", 0),
            "iterations_fine": counts.get("fine", 0),
            "dense_steps": sum(stage.trace.dense_steps for stage in stages),
            "normalizer_scale": float(norm.scale),
        }
        result = Result(T=T, converged=final.converged, iterations=iterations, diagnostics=diagnostics)
        return CPDRun(result=result, stages=stages, normalizer=norm, scale=float(s))

    def _schedule(self, X64: torch.Tensor, Y64: torch.Tensor) -> list[Stage]:
        dtype = DTYPES[self.dtype]
        settings = EMSettings(
            w=float(self.w),
            with_scale=self.with_scale,
            tol=float(self.tol),
            sigma2_min=10.0 * torch.finfo(dtype).eps,
        )
        common = {"dtype": dtype, "block_size": self.block_size}
        if self.mode == "exact":
            return exact_schedule(X64, Y64, settings, self.max_iter, **common)
        return fast_schedule(
            X64,
            Y64,
            settings,
            self.max_iter,
            coarse_points=self.coarse_points,
            coarse_tol=float(self.coarse_tol),
            eps=float(self.truncation_eps),
            **common,
        )
