"""M-step of rigid CPD (docs/algorithms.md §2): weighted Procrustes with reflection guard, scale, σ².

All arithmetic here is float64 (the sums are O(M+N); only the 3×3 SVD goes to numpy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from regbench.methods.cpd.estep import D, Posterior


@dataclass(frozen=True)
class Similarity:
    """T(y) = s·R·y + t in normalised units. R: (3,3) rotation; t: (3,); s: scale (1 when fixed)."""

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    @classmethod
    def identity(cls) -> Similarity:
        """R = I, t = 0, s = 1."""
        return cls(np.eye(D), np.zeros(D), 1.0)

    def apply(self, Y64: torch.Tensor) -> torch.Tensor:
        """T applied to (M,3) float64 points (float64, on their device)."""
        R = torch.as_tensor(self.R, dtype=torch.float64, device=Y64.device)
        t = torch.as_tensor(self.t, dtype=torch.float64, device=Y64.device)
        return self.s * (Y64 @ R.T) + t


def initial_sigma2(X64: torch.Tensor, Y64: torch.Tensor) -> float:
    """σ²₀ = (1/(D·N·M)) Σ_n Σ_m ‖x_n − y_m‖², in closed form:

    (M·tr(XᵀX) + N·tr(YᵀY) − 2·(Σx)ᵀ(Σy)) / (D·M·N). X: (N,3), Y: (M,3), float64.
    """
    N, M = X64.shape[0], Y64.shape[0]
    num = M * (X64 * X64).sum() + N * (Y64 * Y64).sum() - 2.0 * (X64.sum(0) @ Y64.sum(0))
    return float(num) / (D * M * N)


@dataclass(frozen=True)
class MStep:
    """Result of one M-step: the new similarity, σ² and N_P = Σ P (the inlier mass)."""

    T: Similarity
    sigma2: float
    NP: float


def m_step(post: Posterior, X64: torch.Tensor, Y64: torch.Tensor, with_scale: bool) -> MStep:
    """Maximise Q over (R, s, t), then over σ² (Myronenko & Song 2010, Fig. 2).

    Args:
        post: E-step statistics (P1 (M,), Pt1 (N,), PX (M,3), float64).
        X64: (N,3) target; Y64: (M,3) *untransformed* source (the init-posed one), float64.
        with_scale: estimate s; otherwise s = 1.

    With μx = XᵀPt1/N_P, μy = YᵀP1/N_P, X̂ = X − μx, Ŷ = Y − μy and A = X̂ᵀPᵀŶ = (PX − P1 μxᵀ)ᵀŶ:
    R = U·diag(1, 1, det(UVᵀ))·Vᵀ from A = USVᵀ (so det R = +1), s = tr(AᵀR)/tr(Ŷᵀ diag(P1) Ŷ),
    t = μx − sRμy, and σ² = (tr(X̂ᵀ diag(Pt1) X̂) − 2s·tr(AᵀR) + s²·tr(Ŷᵀ diag(P1) Ŷ)) / (N_P·D).
    With the optimal s the σ² numerator is the paper's tr(X̂ᵀdiag(Pt1)X̂) − s·tr(AᵀR); with s = 1 it is
    tr(X̂ᵀdiag(Pt1)X̂) − 2·tr(AᵀR) + tr(Ŷᵀdiag(P1)Ŷ) (not probreg's −tr(AᵀR), which is wrong).
    σ² may come out ≤ 0 through round-off on a perfect fit; the caller handles it.
    """
    NP = float(post.P1.sum())
    mu_x = (X64.T @ post.Pt1) / NP
    mu_y = (Y64.T @ post.P1) / NP
    Yh = Y64 - mu_y
    A = ((post.PX - post.P1[:, None] * mu_x).T @ Yh).cpu().numpy()
    xPx = float(post.Pt1 @ ((X64 - mu_x) ** 2).sum(1))
    yPy = float(post.P1 @ (Yh * Yh).sum(1))
    U, _, Vt = np.linalg.svd(A)
    C = np.eye(D)
    C[-1, -1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ C @ Vt
    trAR = float(np.trace(A.T @ R))
    s = trAR / yPy if with_scale and yPy > 0 else 1.0
    mu_x_np, mu_y_np = mu_x.cpu().numpy(), mu_y.cpu().numpy()
    t = mu_x_np - s * (R @ mu_y_np)
    sigma2 = (xPx - 2.0 * s * trAR + s * s * yPy) / (NP * D)
    return MStep(T=Similarity(R, t, float(s)), sigma2=sigma2, NP=NP)
