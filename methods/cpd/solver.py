"""The EM loop of rigid CPD and the two schedules built on it (``exact`` and ``fast``).

Iteration k runs the E-step at θ_{k−1} (which yields NLL(θ_{k−1})), then the M-step, giving θ_k.
Stopping rules, checked after each M-step in this order (docs/algorithms.md §2):

* σ² ≤ 10·eps of the working dtype (a perfect fit): stop, converged;
* |NLL_k − NLL_{k−1}| < tol·|NLL_k| (relative change; tol = 0 never stops): stop, converged;
* k = max_iter: stop, not converged.

An E-step that gives (almost) no inlier mass, N_P ≤ 1e-9 (every target point an outlier), stops before
its M-step, not converged, keeping θ_{k−1}.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from regbench.methods.cpd.estep import DenseEStep, Posterior, TruncatedEStep
from regbench.methods.cpd.mstep import Similarity, initial_sigma2, m_step

EStep = Callable[[torch.Tensor, float], Posterior]
MIN_INLIER_MASS = 1e-9


@dataclass
class EMTrace:
    """Where one EM run ended and how it got there.

    Attributes:
        T: the final similarity (normalised units). sigma2: the final σ².
        iterations: EM iterations run. stop: ``"tol"``, ``"sigma2"``, ``"max_iter"`` or ``"no_support"``.
        nll: NLL per iteration, at the parameters the iteration started from.
        sigma2_history: σ² after each iteration's M-step.
        n_pairs: source–target pairs the E-steps evaluated, summed.
        dense_steps: how many of the E-steps were dense.
    """

    T: Similarity
    sigma2: float
    iterations: int = 0
    stop: str = "max_iter"
    nll: list[float] = field(default_factory=list)
    sigma2_history: list[float] = field(default_factory=list)
    n_pairs: int = 0
    dense_steps: int = 0

    @property
    def converged(self) -> bool:
        """Stopped on the NLL tolerance or on σ², not on max_iter (or a lack of inliers)."""
        return self.stop in ("tol", "sigma2")


@dataclass(frozen=True)
class EMSettings:
    """What every EM run shares. w: outlier weight; tol: relative NLL change; sigma2_min: 10·eps."""

    w: float
    with_scale: bool
    tol: float
    sigma2_min: float


def run_em(
    estep: EStep,
    X64: torch.Tensor,
    Y64: torch.Tensor,
    start: Similarity,
    sigma2: float,
    settings: EMSettings,
    max_iter: int,
) -> EMTrace:
    """Iterate E- and M-steps from ``start`` and ``sigma2``.

    Args:
        estep: (TY (M,3) float64, σ²) → :class:`Posterior`, bound to the target X64.
        X64: (N,3) target, float64. Y64: (M,3) source (init-posed), float64. Normalised units.
        start, sigma2: the initial similarity and variance.
        settings: shared rules. max_iter: iteration budget (≥ 0).
    """
    trace = EMTrace(T=start, sigma2=sigma2)
    for _ in range(max_iter):
        post = estep(trace.T.apply(Y64), trace.sigma2)
        trace.nll.append(post.nll)
        trace.n_pairs += post.n_pairs
        trace.dense_steps += int(post.dense)
        if not float(post.P1.sum()) > MIN_INLIER_MASS:
            trace.stop = "no_support"
            return trace
        step = m_step(post, X64, Y64, settings.with_scale)
        trace.T, trace.iterations = step.T, trace.iterations + 1
        trace.sigma2 = step.sigma2 if step.sigma2 > settings.sigma2_min else settings.sigma2_min
        trace.sigma2_history.append(trace.sigma2)
        if not step.sigma2 > settings.sigma2_min:
            trace.stop = "sigma2"
            return trace
        if len(trace.nll) > 1 and abs(trace.nll[-1] - trace.nll[-2]) < settings.tol * abs(trace.nll[-1]):
            trace.stop = "tol"
            return trace
    trace.stop = "max_iter"
    return trace


#: Seed of the fast schedule's coarse subsample: fixed, so the result never depends on the rng or repeat.
COARSE_SEED = 20100401


def coarse_index(n: int, k: int) -> np.ndarray | None:
    """Sorted indices of a fixed-seed random subsample of k of n points; ``None`` when n ≤ k (keep all).

    Random sampling keeps the cloud's density, so each coarse E-step sum is an unbiased estimate of the
    full one (a voxel grid would flatten the density and change the objective).
    """
    if n <= k:
        return None
    return np.sort(np.random.default_rng(COARSE_SEED).choice(n, size=k, replace=False))


@dataclass(frozen=True)
class Stage:
    """One EM run of a schedule: its name (``exact``, ``coarse`` or ``fine``) and its trace."""

    name: str
    trace: EMTrace


def exact_schedule(
    X64: torch.Tensor,
    Y64: torch.Tensor,
    settings: EMSettings,
    max_iter: int,
    *,
    dtype: torch.dtype,
    block_size: int,
) -> list[Stage]:
    """Dense blocked E-steps on the full sets for every iteration. X64: (N,3), Y64: (M,3), float64."""
    estep = DenseEStep(X64, dtype, settings.w, block_size)
    trace = run_em(estep, X64, Y64, Similarity.identity(), initial_sigma2(X64, Y64), settings, max_iter)
    return [Stage("exact", trace)]


def fast_schedule(
    X64: torch.Tensor,
    Y64: torch.Tensor,
    settings: EMSettings,
    max_iter: int,
    *,
    dtype: torch.dtype,
    block_size: int,
    coarse_points: int,
    coarse_tol: float,
    eps: float,
) -> list[Stage]:
    """Coarse-to-fine CPD: dense on fixed subsamples while σ is large, then truncated on the full sets.

    1. **coarse**: each set with more than ``coarse_points`` points is replaced by a fixed-seed random
       subsample of that many (:func:`coarse_index`); dense exact E-steps from σ²₀ of the *full* sets,
       until the relative NLL change falls below max(tol, coarse_tol), or for at most max_iter // 2
       iterations. While σ is large against the point spacing, the subsample's mixture is a faithful
       estimate of the full one, at a fraction of the cost (a 2000-point dense step is ~100× cheaper
       than a 20 000-point one). When neither set is larger than ``coarse_points`` this stage is simply
       exact CPD and is the whole schedule.
    2. **fine**: the full sets from the coarse similarity and σ², with the truncated E-step
       (:class:`TruncatedEStep`, exact to ε per term; dense fallback while ρ is still large), the
       user's tol and the remaining iterations. The result is therefore a fixed point of the
       (ε-truncated) full-resolution objective, the same one the exact mode converges to.
    """
    ix, iy = coarse_index(len(X64), coarse_points), coarse_index(len(Y64), coarse_points)
    sigma2 = initial_sigma2(X64, Y64)
    if ix is None and iy is None:
        estep = DenseEStep(X64, dtype, settings.w, block_size)
        return [Stage("exact", run_em(estep, X64, Y64, Similarity.identity(), sigma2, settings, max_iter))]
    Xc = X64 if ix is None else X64[torch.from_numpy(ix).to(X64.device)]
    Yc = Y64 if iy is None else Y64[torch.from_numpy(iy).to(Y64.device)]
    coarse_settings = replace(settings, tol=max(settings.tol, coarse_tol))
    coarse_estep = DenseEStep(Xc, dtype, settings.w, block_size)
    coarse = run_em(coarse_estep, Xc, Yc, Similarity.identity(), sigma2, coarse_settings, max_iter // 2)
    stages = [Stage("coarse", coarse)]
    if coarse.stop == "no_support":
        return stages
    fallback = DenseEStep(X64, dtype, settings.w, block_size)
    fine_estep = TruncatedEStep(X64, settings.w, eps, fallback)
    fine = run_em(fine_estep, X64, Y64, coarse.T, coarse.sigma2, settings, max_iter - coarse.iterations)
    return [*stages, Stage("fine", fine)]
