"""E-steps of rigid CPD (docs/algorithms.md §2): the exact blocked dense one and the KD-tree truncated one.

Both are callables ``(TY, σ²) → Posterior`` bound to a static target: they return the sufficient
statistics of the M-step and the mixture's negative log-likelihood at the parameters they were given.
Notation: the target X (N,3) is the fixed set, the transformed source TY (M,3) holds the GMM centroids,
all in normalised units; σ² is the shared isotropic variance, w ∈ [0, 1) the outlier weight.

The density of a target point is p(x) = (1−w)/M Σ_m 𝒩(x; T(y_m), σ²I) + w/N, so with
S_n = Σ_m exp(−‖x_n − T(y_m)‖²/2σ²) and c = (2πσ²)^{D/2}·w/(1−w)·M/N,

    NLL = −Σ_n log(S_n + c) + N·(D/2·log(2πσ²) − log((1−w)/M)),
    P_mn = exp(−‖x_n − T(y_m)‖²/2σ²) / (S_n + c).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

D = 3

#: Lowest exponent passed to ``exp``: float32 ``exp`` is 4–5× slower below about −88 (docs/packages.md), where
#: its results turn subnormal; float64's subnormals start below about −708, hence −700. Each column's
#: exponents are shifted so that its largest is 0, so a clamped term (≤ e^−87 ≈ 1.6e-38 of the largest)
#: changes no column sum.
EXP_FLOOR = {torch.float32: -87.0, torch.float64: -700.0}

#: The truncated E-step falls back to the dense one when the pairs within ρ would exceed this share of
#: M·N (sparse work costs ~10× dense work per pair) or this many pairs (memory: ~120 bytes a pair).
SPARSE_MAX_SHARE = 0.05
SPARSE_MAX_PAIRS = 1 << 22
_ESTIMATE_SAMPLE = 256


@dataclass
class Posterior:
    """Sufficient statistics of one E-step, float64 tensors on the working device.

    Attributes:
        P1: (M,) Σ_n P_mn, the responsibility mass of each source point.
        Pt1: (N,) Σ_m P_mn, the inlier mass of each target point.
        PX: (M,3) Σ_n P_mn x_n.
        nll: the mixture's negative log-likelihood at the E-step's parameters (a Python float).
        n_pairs: source–target pairs evaluated (M·N for a dense E-step).
        dense: whether the step was dense (exact).
    """

    P1: torch.Tensor
    Pt1: torch.Tensor
    PX: torch.Tensor
    nll: float
    n_pairs: int
    dense: bool = True


def log_outlier_constant(sigma2: float, w: float, M: int, N: int) -> float:
    """log c, c = (2πσ²)^{D/2}·w/(1−w)·M/N; −inf when w = 0."""
    if w == 0.0:
        return -math.inf
    return D / 2 * math.log(2 * math.pi * sigma2) + math.log(w / (1 - w)) + math.log(M / N)


def nll_offset(sigma2: float, w: float, M: int, N: int) -> float:
    """The S-independent part of the NLL: N·(D/2·log(2πσ²) − log((1−w)/M))."""
    return N * (D / 2 * math.log(2 * math.pi * sigma2) - math.log((1 - w) / M))


def truncation_radius(sigma2: float, eps: float) -> float:
    """ρ = σ·sqrt(2 ln(1/ε)): a Gaussian term beyond ρ is below ε times the term at distance 0."""
    return math.sqrt(sigma2) * math.sqrt(2.0 * math.log(1.0 / eps))


def to_numpy64(points: torch.Tensor) -> np.ndarray:
    """(K,3) tensor on any device → float64 numpy array (for scipy)."""
    return points.detach().to("cpu", torch.float64).numpy()


class DenseEStep:
    """Exact E-step over blocks of target columns; memory M·block_size in the working dtype.

    Args:
        X64: (N,3) float64 target points, on the working device.
        dtype: working dtype of the blocks (float32 or float64).
        w: outlier weight. block_size: target columns per block.

    Each column's normaliser S_n + c is local to its block, so the blocks are independent and the
    result is exact. The exponents −‖y_m − x_n‖²/2σ² come from one fused matmul of augmented (M,5) and
    (5,b) matrices; each column is then shifted to a maximum of 0 before ``exp`` (so no column
    underflows, whatever σ) and clamped at :data:`EXP_FLOOR`. The shift is undone in float64.
    """

    def __init__(self, X64: torch.Tensor, dtype: torch.dtype, w: float, block_size: int) -> None:
        self.X64, self.dtype, self.w, self.block_size = X64, dtype, w, block_size

    def __call__(self, TY: torch.Tensor, sigma2: float) -> Posterior:
        """E-step at the (M,3) float64 transformed source TY and σ²."""
        X, f64, dt = self.X64, torch.float64, self.dtype
        M, N, dev = TY.shape[0], X.shape[0], TY.device
        inv2s = 1.0 / (2.0 * sigma2)
        log_c = torch.tensor(log_outlier_constant(sigma2, self.w, M, N), dtype=f64, device=dev)
        y_aug = torch.cat([TY, (TY * TY).sum(1, keepdim=True), torch.ones_like(TY[:, :1])], dim=1).to(dt)
        P1 = torch.zeros(M, dtype=f64, device=dev)
        PX = torch.zeros(M, D, dtype=f64, device=dev)
        Pt1 = torch.empty(N, dtype=f64, device=dev)
        log_den_sum = torch.zeros((), dtype=f64, device=dev)
        for start in range(0, N, self.block_size):
            Xb = X[start : start + self.block_size]
            ones = torch.ones_like(Xb[:, :1])
            # Z_mn = −(‖y_m‖² + ‖x_n‖² − 2 y_mᵀx_n)/2σ², in one matmul.
            x_aug = torch.cat([2.0 * inv2s * Xb, -inv2s * ones, -inv2s * (Xb * Xb).sum(1, keepdim=True)], 1)
            Z = y_aug @ x_aug.to(dt).T  # (M,b)
            lead = Z.amax(dim=0)
            E = Z.sub_(lead).clamp_(min=EXP_FLOOR[dt]).exp_()  # in place; the largest is 1 per column
            S = E.sum(dim=0).to(f64)  # S_n·e^{−lead_n}
            lead = lead.to(f64)
            log_den = torch.logaddexp(torch.log(S) + lead, log_c)  # log(S_n + c)
            inv = torch.exp(lead - log_den)  # P_mn = E_mn · inv_n
            Pt1[start : start + len(Xb)] = S * inv
            acc = (E @ (torch.cat([Xb, ones], dim=1) * inv[:, None]).to(dt)).to(f64)  # (M,4): PX | P1
            PX += acc[:, :D]
            P1 += acc[:, D]
            log_den_sum += log_den.sum()
        nll = -float(log_den_sum) + nll_offset(sigma2, self.w, M, N)
        return Posterior(P1=P1, Pt1=Pt1, PX=PX, nll=nll, n_pairs=M * N, dense=True)


class TruncatedEStep:
    """E-step over the source–target pairs closer than ρ = σ·sqrt(2 ln(1/ε)) (MATLAB ``cpd_Pappmex``).

    Args:
        X64: (N,3) float64 target points, on the working device. w: outlier weight. eps: ε ∈ (0, 1).
        fallback: the dense E-step used when the pairs within ρ would be too many
            (:data:`SPARSE_MAX_SHARE`, :data:`SPARSE_MAX_PAIRS`), estimated from 256 evenly spaced
            source points before any pair is listed.

    A KD-tree on the static target is built once; each step builds one on TY (O(M log M)) and lists all
    pairs within ρ (``sparse_distance_matrix``): no neighbour cap, so each kept term is ≥ ε and each
    dropped one < ε of the largest possible term. The pair arithmetic is float64 (it is O(pairs)); sums
    over sources per target use ``index_add_`` (deterministic on CPU). A target with no source within ρ
    has S_n = 0: with w > 0 it is an outlier (P = 0, as the exact E-step nearly gives); with w = 0 it
    is left out of this step, and its NLL term counts as if one source lay at ρ (S_n = ε), which keeps
    the NLL finite for the stopping rule.

    The KD-tree work runs on the calling thread: scipy's worker threads compete with torch's
    spin-waiting OpenMP pool, which made a 5000-point fast run 10× slower on 2 cores.
    """

    def __init__(self, X64: torch.Tensor, w: float, eps: float, fallback: DenseEStep) -> None:
        self.X64, self.w, self.eps, self.fallback = X64, w, eps, fallback
        self.tree = cKDTree(to_numpy64(X64))

    def _too_many_pairs(self, ty: np.ndarray, radius: float) -> bool:
        M, N = len(ty), self.X64.shape[0]
        sample = ty[np.linspace(0, M - 1, min(M, _ESTIMATE_SAMPLE)).astype(np.int64)]
        counts = self.tree.query_ball_point(sample, radius, return_length=True)
        expected = float(np.mean(counts)) * M
        return expected > min(SPARSE_MAX_SHARE * M * N, SPARSE_MAX_PAIRS)

    def __call__(self, TY: torch.Tensor, sigma2: float) -> Posterior:
        """E-step at the (M,3) float64 transformed source TY and σ²; dense when truncation would not pay."""
        ty = to_numpy64(TY)
        radius = truncation_radius(sigma2, self.eps)
        if self._too_many_pairs(ty, radius):
            return self.fallback(TY, sigma2)
        X64, f64 = self.X64, torch.float64
        M, N, dev = TY.shape[0], X64.shape[0], TY.device
        pairs = cKDTree(ty).sparse_distance_matrix(self.tree, radius, output_type="ndarray")
        i = torch.from_numpy(pairs["i"].astype(np.int64)).to(dev)
        j = torch.from_numpy(pairs["j"].astype(np.int64)).to(dev)
        d = torch.from_numpy(pairs["v"]).to(dev)
        E = torch.exp(d * d * (-1.0 / (2.0 * sigma2)))
        S = torch.zeros(N, dtype=f64, device=dev).index_add_(0, j, E)
        den = S + (math.exp(log_outlier_constant(sigma2, self.w, M, N)) if self.w > 0 else 0.0)
        inv = torch.where(den > 0, 1.0 / den.clamp(min=torch.finfo(f64).tiny), torch.zeros_like(den))
        P = E * inv[j]
        P1 = torch.zeros(M, dtype=f64, device=dev).index_add_(0, i, P)
        PX = torch.zeros(M, D, dtype=f64, device=dev).index_add_(0, i, P[:, None] * X64[j])
        log_den = torch.log(torch.where(den > 0, den, torch.full_like(den, self.eps)))
        nll = -float(log_den.sum()) + nll_offset(sigma2, self.w, M, N)
        return Posterior(P1=P1, Pt1=S * inv, PX=PX, nll=nll, n_pairs=len(pairs), dense=False)
